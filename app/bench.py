"""`softarm bench sim`: how fast the headless engine runs, beside python-control's simulator.

Figures, not pass/fail: the machines are shared and noisy, so each figure is the median of
several repetitions measured in this one run, and the ratio to the peer is taken from the
same run.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import Progress

from app.channels import TICK_HZ
from app.control.gains import PRESETS
from app.experiments.plans import SinePlan
from app.experiments.runner import run_metrics, simulate_plan
from app.experiments.service import run_experiment
from drivers.params import JointParams

_console = Console(stderr=True)


def python_control_peer(duration_s: float = 10.0, rate_hz: float = TICK_HZ) -> float:
    """Wall time of python-control's input_output_response on a simpler version of the loop.

    The loop as one would write it with python-control: a discrete-time system at the
    loop's 2 kHz whose update runs the paper's PI-MBPI cascade and advances the plant of
    eqs. 3–5 with the PCU lag (eq. 4) by five semi-implicit Euler substeps (10 kHz, as
    softarm's plant), tracking the same sine. No muscles, friction or sensors: simpler.
    """
    import control as ct

    p = JointParams()
    ar2, br = p.stiffness_nm_per_rad, p.torque_gain_nm_per_kgcm2
    kpp, kip, kpt, kit = 4.0, 8.0, 0.1, 10.0
    dt = 1.0 / rate_hz
    h = dt / 5

    def update(t: float, x: np.ndarray, u: np.ndarray, params: dict[str, Any]) -> np.ndarray:
        phi, omega, dp, i_pos, i_tau = x
        ref = 0.15 * np.sin(2.0 * t)
        tau = ar2 * phi + br * dp - p.C * omega**3 - p.D * omega
        e = ref - phi
        tau_ref = min(max(kpp * e + i_pos, -10.0), 10.0)
        e_tau = tau_ref - tau
        dp_cmd = min(max(kpt * e_tau + i_tau, -p.dp_max), p.dp_max)
        for _ in range(5):
            dp += h * (dp_cmd - dp) / p.T_C
            tau = ar2 * phi + br * dp - p.C * omega**3 - p.D * omega
            omega += h * tau / p.J
            phi += h * omega
        return np.array([phi, omega, dp, i_pos + kip * e * dt, i_tau + kit * e_tau * dt])

    sys = ct.nlsys(update, None, inputs=0, outputs=None, states=5, dt=dt, name="loop")
    t = np.arange(round(duration_s * rate_hz)) * dt
    t0 = time.perf_counter()
    ct.input_output_response(sys, t, 0.0, np.zeros(5))
    return time.perf_counter() - t0


def _rig_sine(plan: SinePlan, repeats: int) -> dict[str, float]:
    """The same sine on testbed-pair's first joint, the second holding, in the rig's engine: its
    median wall time and real-time factor (the cost of a joint in a rig beside a joint alone)."""
    from app.experiments.runner import RigJointRun, simulate_rig_plan
    from app.rigs.store import load_rig

    rig = load_rig("testbed-pair", None)
    joints = [RigJointRun(j.name, j.plant, j.controller_model(), i == 0, i) for i, j in enumerate(rig.joints)]
    simulate_rig_plan(plan, joints, "pi-mbpi")  # compile (or load the cache) outside the timings
    wall = statistics.median(simulate_rig_plan(plan, joints, "pi-mbpi", seed=i)[0].sim_wall_s for i in range(repeats))
    return {"sim_wall_s": wall, "realtime_factor": plan.duration_s / wall}


def bench_sim(runs: int = 1000, repeats: int = 7, json_out: bool = False) -> dict[str, Any]:
    """Single 10 s pi-mbpi sine run (sim and end to end), `runs` varied-gain runs, and the peer."""
    plan = SinePlan()
    simulate_plan(plan, "pi-mbpi")  # compile (or load the cache) outside the timings
    sim_walls = [simulate_plan(plan, "pi-mbpi", seed=i).sim_wall_s for i in range(repeats)]
    sim_wall = statistics.median(sim_walls)
    with tempfile.TemporaryDirectory() as tmp:
        ends = [run_experiment(plan, "pi-mbpi", seed=i, data_dir=Path(tmp)).wall_s for i in range(repeats)]
    end_wall = statistics.median(ends)
    rig = _rig_sine(plan, repeats)

    rng = np.random.default_rng(0)
    base = PRESETS["pi-mbpi"].gains
    keys = ("Kp_pos", "Ki_pos", "Kp_tau", "Ki_tau")
    t0 = time.perf_counter()
    worst = 0.0
    with Progress(console=_console, transient=True, disable=json_out) as progress:
        task = progress.add_task(f"{runs} sine runs", total=runs)
        for i in range(runs):
            gains = {k: base[k] * float(rng.uniform(0.7, 1.3)) for k in keys}
            result = simulate_plan(plan, "pi-mbpi", gains, seed=i)
            worst = max(worst, run_metrics(result)["max_abs_error_rad"])
            progress.advance(task)
    batch_wall = time.perf_counter() - t0

    peer = python_control_peer(plan.duration_s)
    out: dict[str, Any] = {
        "sine_10s": {
            "sim_wall_s": sim_wall,
            "realtime_factor": plan.duration_s / sim_wall,
            "end_to_end_wall_s": end_wall,
            "end_to_end_realtime_factor": plan.duration_s / end_wall,
        },
        "batch": {
            "runs": runs,
            "wall_s": batch_wall,
            "per_run_ms": 1e3 * batch_wall / runs,
            "worst_max_abs_error_rad": worst,
        },
        "python_control": {"wall_s": peer, "realtime_factor": plan.duration_s / peer, "speedup": peer / sim_wall},
        "rig_pair": {**rig, "per_joint_ratio": rig["sim_wall_s"] / 2 / sim_wall},
        "repeats": repeats,
    }
    if not json_out:
        c = Console()
        s, b, pc = out["sine_10s"], out["batch"], out["python_control"]
        c.print(
            f"10 s pi-mbpi sine, simulation: {1e3 * s['sim_wall_s']:.2f} ms (median of {repeats}) "
            f"= {s['realtime_factor']:.0f}x real time"
        )
        c.print(
            f"  with metrics and run file: {1e3 * s['end_to_end_wall_s']:.1f} ms "
            f"= {s['end_to_end_realtime_factor']:.0f}x real time"
        )
        rp = out["rig_pair"]
        c.print(
            f"  on testbed-pair (two joints, one engine): {1e3 * rp['sim_wall_s']:.2f} ms "
            f"= {rp['realtime_factor']:.0f}x real time; per joint {rp['per_joint_ratio']:.2f}x one joint's alone"
        )
        c.print(
            f"{runs} runs with varied gains, metrics each, no signals kept: {b['wall_s']:.2f} s "
            f"({b['per_run_ms']:.2f} ms per run)"
        )
        c.print(
            f"python-control input_output_response, same 10 s: {pc['wall_s']:.2f} s "
            f"({pc['realtime_factor']:.1f}x real time); softarm is {pc['speedup']:.0f}x faster"
        )
    return out
