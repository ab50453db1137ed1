"""`softarm bench identify`: how fast a fit runs and how well it recovers rigs it was not told about.

Figures, not pass/fail: each rig draws A, B, D, T_C and J within ±30 % of the paper's, runs the
identification sequence headless on the simulator (pcu-steps, a 30 s multisine, and a held-out
multisine), fits, and reports the recovered values beside the hidden ones; the fit of the
30 s multisine alone is timed (median of `repeat`), measured in this one run.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from app.experiments.plans import MultisinePlan, PcuStepsPlan, Plan, StaticLadderPlan
from app.experiments.runner import simulate_plan
from app.ident.identify import identify
from app.ident.signals import RunSignals
from drivers.params import JointParams
from drivers.sim.params import PlantParams

DRAWN = ("A", "B", "D", "T_C", "J")
"""The parameters a hidden rig draws within ±30 % of the paper's."""


def hidden_rig(seed: int, spread: float = 0.3) -> PlantParams:
    """A simulated rig whose A, B, D, T_C and J are each drawn within ±spread of the paper's."""
    rng = np.random.default_rng(seed)
    p = JointParams()
    return PlantParams(**{k: getattr(p, k) * float(1.0 + rng.uniform(-spread, spread)) for k in DRAWN})


def run_signals(plan: Plan, plant: PlantParams, seed: int) -> RunSignals:
    """A headless run of an identification plan, as `softarm identify` reads a recorded one."""
    c = simulate_plan(plan, "off", plant=plant, seed=seed).channels()
    names = ("t_s", "dp_cmd_kgcm2", "p1_kgcm2", "p2_kgcm2", "angle_rad", "torque_meas_nm")
    t, dp, p1, p2, angle, tau = (c[k].copy() for k in names)
    return RunSignals(f"{plan.kind}-{seed}", plan.kind, plan.model_dump(mode="json"), t, dp, p1, p2, angle, tau)


def fitting_runs(plant: PlantParams, seed: int) -> list[RunSignals]:
    """A hidden rig's pcu-steps and 30 s multisine, headless (seeds 3·seed and 3·seed + 1)."""
    return [run_signals(PcuStepsPlan(), plant, 3 * seed), run_signals(MultisinePlan(), plant, 3 * seed + 1)]


def sequence_s() -> float:
    """Rig time of the identification sequence with its defaults: pcu-steps, multisine, static-ladder."""
    return PcuStepsPlan().duration_s + MultisinePlan().duration_s + StaticLadderPlan().duration_s


def bench_identify(rigs: int = 3, repeat: int = 3, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Fit time of a 30 s multisine (median of `repeat`) and the recovery of `rigs` hidden rigs."""
    say = progress or (lambda _m: None)
    rows: list[dict[str, Any]] = []
    for seed in range(rigs):
        say(f"rig {seed + 1} of {rigs}")
        plant = hidden_rig(seed)
        fit_runs = fitting_runs(plant, seed)
        held_out = [run_signals(MultisinePlan(n_freqs=12, f_max_hz=8.0), plant, 3 * seed + 2)]
        result = identify(fit_runs, held_out)
        hidden = {"A_r2": plant.stiffness_nm_per_rad, "B_r": plant.torque_gain_nm_per_kgcm2, "D": plant.D,
                  "T_C": plant.T_C, "J": plant.J}  # fmt: skip
        p = {k: v.value for k, v in result.params.items()}
        got = {"A_r2": p["A"] * plant.r**2, "B_r": p["B"] * plant.r, "D": p["D"], "T_C": p["T_C"], "J": p["J"]}
        rows.append({
            "rig": seed,
            "hidden": hidden,
            "recovered": got,
            "error_pct": {k: 100.0 * (got[k] / hidden[k] - 1.0) for k in hidden},
            "validation_fit_pct": (result.validation_fit_pct or {}).get("angle_rad"),
        })  # fmt: skip
    say("timing the fit")
    one = [run_signals(MultisinePlan(), hidden_rig(0), 99)]
    identify(one)  # compiled code warmed
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        identify(one)
        times.append(time.perf_counter() - t0)
    return {
        "fit_30s_multisine_s": statistics.median(times),
        "fit_times_s": times,
        "sequence_rig_time_s": sequence_s(),
        "rigs": rows,
    }


def _demands(plant: PlantParams, controller: str, gains: dict[str, Any] | None, model: JointParams) -> dict[str, Any]:
    """The paper's three demands on `plant`: step and load overshoot < 10 %, the sine's max error
    at most a third of PID-ZN's on the same rig."""
    from app.experiments.plans import LoadPlan, SinePlan, StepPlan
    from app.experiments.runner import run_metrics

    def run(plan: Plan, ctrl: str, g: dict[str, Any] | None, m: JointParams) -> dict[str, Any]:
        return run_metrics(simulate_plan(plan, ctrl, g, plant=plant, model=m, seed=1))

    step = run(StepPlan(), controller, gains, model)["overshoot_pct"]
    load = run(LoadPlan(), controller, gains, model)["overshoot_pct"]
    sine = run(SinePlan(), controller, gains, model)["max_abs_error_rad"]
    sine_pid = run(SinePlan(), "pid-zn", None, JointParams())["max_abs_error_rad"]
    met = step is not None and load is not None and step < 10.0 and load < 10.0 and sine <= sine_pid / 3.0
    return {"step_overshoot_pct": step, "load_overshoot_pct": load, "sine_max_error_rad": sine,
            "sine_max_error_pid_zn_rad": sine_pid, "meets_demands": bool(met)}  # fmt: skip


TUNE_SPREAD = 0.05
"""The A, B spread tune's scenarios take about an identified model (±10 % cost the load demand on rig 1)."""


def bench_bringup(rigs: int = 3, budget: int = 400, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Per hidden rig, on the paper's three demands: the PI-MBPI on the paper's model (its preset
    gains), on the identified model (pcu-steps + multisine) with the preset gains, and on the
    identified model with gains from `softarm tune --calibration`'s search."""
    from app.studies.tune import TuneSpec, tune

    say = progress or (lambda _m: None)
    rows: list[dict[str, Any]] = []
    for seed in range(rigs):
        say(f"rig {seed + 1} of {rigs}: identify")
        plant = hidden_rig(seed)
        identified = identify(fitting_runs(plant, seed)).joint_params(JointParams())
        say(f"rig {seed + 1} of {rigs}: tune on the identified model")
        # ±5 % about the identified model: the fit recovers A r², B r within about 1 %.
        spec = TuneSpec("pi-mbpi", budget=budget, seed=0, spread=TUNE_SPREAD, min_damping=0.1,
                        model=identified.model_dump())  # fmt: skip
        tuned = tune(spec).gains
        say(f"rig {seed + 1} of {rigs}: the demands")
        rows.append({
            "rig": seed,
            "paper_model": _demands(plant, "pi-mbpi", None, JointParams()),
            "calibrated_preset": _demands(plant, "pi-mbpi", None, identified),
            "calibrated": _demands(plant, "pi-mbpi", tuned, identified),
            "tuned_gains": tuned,
        })  # fmt: skip
    return {"rigs": rows, "budget": budget}
