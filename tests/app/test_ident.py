"""Identification: the plans that excite the rig, and the fits that recover its model (eq. 3–5)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app.experiments.plans import MultisinePlan, PcuStepsPlan, StaticLadderPlan, parse_plan, runs_controller
from app.experiments.program import is_open_loop
from app.ident.bench import hidden_rig, run_signals
from app.ident.fit import fit_pct
from app.ident.identify import identify
from app.ident.joint import fit_joint
from app.ident.pcu import fit_pcu, simulate_pcu
from app.ident.runs import check_excitation
from app.ident.signals import RunSignals
from drivers.params import JointParams
from drivers.sim.params import PlantParams


def signals(plan, plant: PlantParams, seed: int = 0, sensors: bool = True) -> RunSignals:
    """A headless run of an identification plan as identify reads it (without force sensors: NaN)."""
    run = run_signals(plan, plant, seed)
    return run if sensors else replace(run, torque_meas_nm=np.full(run.t_s.size, np.nan))


# -- the plans --------------------------------------------------------------------------------


def test_identification_plans_drive_the_valves_within_their_bounds() -> None:
    for plan in (PcuStepsPlan(), MultisinePlan(), StaticLadderPlan()):
        assert not runs_controller(plan) and is_open_loop(plan.program())
        t = np.arange(0.0, plan.duration_s, 5e-4)
        dp = plan.open_loop_dp(t)
        assert np.all(np.isfinite(dp)) and np.max(np.abs(dp)) <= 2.0
    ms = MultisinePlan(amplitude_kgcm2=1.2, offset_kgcm2=0.3)
    dp = ms.open_loop_dp(np.arange(0.0, ms.duration_s, 5e-4))
    assert np.max(np.abs(dp - 0.3)) == pytest.approx(1.2, rel=1e-6)  # the peak is the amplitude asked for
    assert dp[0] == pytest.approx(0.3) and abs(dp[-1] - 0.3) < 1e-3  # faded in and out
    ladder = StaticLadderPlan(levels_per_side=2, dp_peak_kgcm2=1.0)
    assert ladder.schedule() == [0.5, 1.0, 0.5, 0.0, -0.5, -1.0, -0.5, 0.0]


def test_a_schedule_sets_the_run_length_unless_one_is_given() -> None:
    assert parse_plan({"kind": "pcu-steps", "hold_s": 1.0}).duration_s == pytest.approx(0.2 + 12 * 1.0 + 0.1)
    with pytest.raises(ValueError, match=r"duration_s: the schedule needs 12\.2 s"):
        parse_plan({"kind": "pcu-steps", "hold_s": 1.0, "duration_s": 3.0})


@pytest.mark.parametrize(
    ("data", "named"),
    [
        ({"kind": "pcu-steps", "levels_kgcm2": [0.0, 1.0]}, "levels_kgcm2: each level must be a step"),
        ({"kind": "pcu-steps", "levels_kgcm2": [2.5]}, "levels_kgcm2"),
        ({"kind": "pcu-steps", "levels_kgcm2": []}, "levels_kgcm2"),
        ({"kind": "multisine", "amplitude_kgcm2": 1.5, "offset_kgcm2": 0.8}, "amplitude_kgcm2"),
        ({"kind": "multisine", "f_min_hz": 5.0, "f_max_hz": 1.0}, "f_max_hz"),
        ({"kind": "multisine", "ramp_s": 8.0, "duration_s": 10.0}, "ramp_s"),
        ({"kind": "multisine", "n_freqs": 65}, "n_freqs"),
        ({"kind": "static-ladder", "levels_per_side": 17}, "levels_per_side"),
        ({"kind": "static-ladder", "dp_peak_kgcm2": float("nan")}, "dp_peak_kgcm2"),
    ],
)
def test_bad_identification_plans_are_refused_by_name(data: dict, named: str) -> None:
    with pytest.raises(ValueError, match=named):
        parse_plan(data)


# -- the fits ---------------------------------------------------------------------------------


def test_fit_pct_is_the_toolbox_nrmse() -> None:
    y = np.sin(np.linspace(0.0, 10.0, 500))
    assert fit_pct(y, y) == pytest.approx(100.0)
    assert fit_pct(y, np.full_like(y, y.mean())) == pytest.approx(0.0)
    assert fit_pct(y, y + 0.1 * (y - y.mean())) == pytest.approx(90.0)
    assert fit_pct(np.ones(10), np.ones(10)) is None


def test_the_pcu_fit_recovers_lag_gain_and_dead_time_with_honest_intervals() -> None:
    t = np.arange(0.0, 6.0, 5e-4)
    cmd = np.where((t > 0.5) & (t < 2.0), 1.0, 0.0) - np.where((t > 3.0) & (t < 4.5), 0.7, 0.0)
    y = simulate_pcu(t, cmd, 0.0, 0.23, 0.9, 0.012) + np.random.default_rng(0).normal(0.0, 0.005, t.size)
    zeros = np.zeros_like(t)
    run = RunSignals("r", "pcu-steps", {}, t, cmd, 3.0 - y, 3.0 + y, zeros, zeros)
    fit = fit_pcu([run])
    for est, true in ((fit.T_C, 0.23), (fit.K_C, 0.9), (fit.dead_time_s, 0.012)):
        lo, hi = est.ci95
        assert lo <= true <= hi and abs(est.value - true) < 0.02 * max(true, 0.05)


@pytest.mark.parametrize("seed", [3])  # another rig: tests/system/test_calibrate.py, over the testbed
def test_identify_recovers_a_rig_nobody_told_softarm_about(seed: int) -> None:
    """A, B, D, T_C, J drawn within ±30 %: A r², B r, T_C, J within 5 %, D within 20 %, and the
    identified model reproduces a held-out run (validation fit ≥ 90 % on the angle)."""
    plant = hidden_rig(seed)
    runs = [signals(PcuStepsPlan(), plant, seed), signals(MultisinePlan(), plant, seed + 1)]
    held_out = [signals(MultisinePlan(n_freqs=12, f_max_hz=8.0), plant, seed + 2)]
    result = identify(runs, held_out)
    p = result.params
    r = plant.r
    assert p["A"].value * r**2 == pytest.approx(plant.A * r**2, rel=0.05)
    assert p["B"].value * r == pytest.approx(plant.B * r, rel=0.05)
    assert p["T_C"].value == pytest.approx(plant.T_C, rel=0.05)
    assert p["J"].value == pytest.approx(plant.J, rel=0.05)
    assert p["D"].value == pytest.approx(plant.D, rel=0.2)
    assert result.validation_fit_pct is not None and result.validation_fit_pct["angle_rad"] >= 90.0
    assert result.fit_pct["angle_rad"] >= 90.0 and result.fit_pct["dp_kgcm2"] >= 90.0
    out = result.as_dict()
    assert set(out) >= {"params", "fit_pct", "validation_fit_pct", "runs", "warnings", "whiteness"}
    assert set(out["params"]["A"]) == {"value", "stderr", "ci95"}
    model = result.joint_params(JointParams())
    assert pytest.approx(plant.K_J, rel=0.05) == model.K_J


def test_without_force_sensors_J_must_be_given_and_the_rest_is_recovered() -> None:
    plant = hidden_rig(5)
    runs = [signals(MultisinePlan(), plant, 1, sensors=False)]
    with pytest.raises(ValueError, match="J: no force sensors"):
        fit_joint(runs, None)
    fit = fit_joint(runs, plant.J)
    assert fit.source == "J given" and fit.J.value == plant.J
    assert fit.k.value == pytest.approx(plant.A * plant.r**2, rel=0.05)
    assert fit.g.value == pytest.approx(plant.B * plant.r, rel=0.05)


@pytest.mark.parametrize("hysteresis", [0.0, 0.15])
def test_the_static_ladder_gives_K_J_and_the_hysteresis_loop(hysteresis: float) -> None:
    plant = PlantParams(hysteresis=hysteresis)
    ladder = signals(StaticLadderPlan(), plant)
    result = identify([signals(PcuStepsPlan(), plant), ladder])
    assert result.static is not None
    assert result.static.K_J_rad_per_kgcm2 == pytest.approx(plant.K_J, rel=0.05)
    width = result.static.hysteresis_rad
    assert width is not None and ((width > 0.01) if hysteresis else (width < 0.005))


def test_a_run_that_excites_nothing_is_refused_by_name() -> None:
    t = np.arange(0.0, 2.0, 5e-4)
    flat = np.zeros_like(t)
    run = RunSignals("quiet-run", "multisine", {}, t, flat + 0.001 * np.sin(t), flat + 3, flat + 3, flat, flat)
    with pytest.raises(ValueError, match="quiet-run: too little excitation"):
        check_excitation(run)
    with pytest.raises(ValueError, match="dynamic run"):
        identify([signals(StaticLadderPlan(levels_per_side=1, hold_s=0.5), PlantParams())])


def test_the_live_loop_runs_a_multisine_exactly_as_planned() -> None:
    """The program is the one implementation: the live loop's Δp is the plan's, tick for tick."""
    import uuid

    from app.channels import CH
    from app.control.layout import N_GAINS
    from app.rt import shm
    from app.rt.client import ControlClient
    from app.rt.commands import Cmd
    from app.rt.loop import ControlLoop
    from drivers.sim.driver import SimHardware

    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    loop = ControlLoop(SimHardware(seed=1), name=name, speed=0.0)
    loop.open()
    client = ControlClient(name)
    try:
        plan = MultisinePlan(duration_s=2.0, ramp_s=0.2)
        reader = shm.SegmentReader(name)
        seq = client.send(Cmd.PLAN, (client.presets.index("pi-mbpi"),),
                          np.concatenate([plan.program(), np.zeros(2 * N_GAINS)]))  # fmt: skip
        loop.run(duration_s=0.01)
        assert client.wait(seq, 0.1).applied
        loop.run(duration_s=2.1)
        st = client.state()
        reader.next_index = int(st["plan_start_index"])
        rows, idx, _ = reader.read_new()
        rows = rows[idx < int(st["plan_end_index"])]
        t = rows[:, CH["t_s"]] - rows[0, CH["t_s"]]
        assert np.max(np.abs(rows[:, CH["dp_cmd_kgcm2"]] - plan.open_loop_dp(t))) < 1e-9
        assert client.state()["fault"] == 0.0
        reader.close()
    finally:
        client.close()
        loop.close()
        shm.segment_path(name).unlink(missing_ok=True)


def test_without_force_sensors_a_run_with_a_known_added_inertia_gives_J() -> None:
    """The paper's 0.8 kg load: a multisine with it beside one without pins J (and with it the scale
    of A, B, C, D) on a rig without force sensors."""
    plant = hidden_rig(9)
    added = plant.inertia_with_load(0.8) - plant.J
    free = signals(MultisinePlan(), plant, 1, sensors=False)
    loaded = replace(signals(MultisinePlan(load_kg=0.8), plant, 2, sensors=False), added_inertia_kgm2=added)
    fit = fit_joint([free, loaded], None)
    assert fit.source == "added inertia"
    assert fit.J.value == pytest.approx(plant.J, rel=0.05) and fit.J.stderr is not None
    assert fit.k.value == pytest.approx(plant.A * plant.r**2, rel=0.05)
    assert fit.g.value == pytest.approx(plant.B * plant.r, rel=0.05)
    with pytest.raises(ValueError, match="added inertia"):
        fit_joint([free], None)
    # with force sensors, each run's J comes from its own torque, the added inertia taken off
    fit = fit_joint([signals(MultisinePlan(), plant, 1), replace(signals(MultisinePlan(load_kg=0.8), plant, 2),
                                                                added_inertia_kgm2=added)], None)  # fmt: skip
    assert fit.J.value == pytest.approx(plant.J, rel=0.05)
