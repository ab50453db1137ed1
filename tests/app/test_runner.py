"""The headless engine: same code as the live loop, deterministic, and the plans it runs."""

from __future__ import annotations

import numpy as np
import pytest

from app.channels import CH
from app.control.layout import Y
from app.experiments.plans import LoadPlan, SinePlan, StepPlan, TorqueStepPlan, parse_plan
from app.experiments.runner import DT_S, simulate_plan
from drivers.sim.driver import SimHardware
from tests.app.loop_helpers import Loop


@pytest.mark.parametrize("controller", ["pid-zn", "pi-pi", "pi-mbpi"])
def test_headless_engine_equals_the_protocol_loop(controller: str) -> None:
    """The compiled engine and a read/tick/write loop over SimHardware give the same run."""
    plan = SinePlan(duration_s=2.0)
    headless = simulate_plan(plan, controller, seed=7)
    ref = plan.reference(np.arange(round(plan.duration_s / DT_S)) * DT_S)
    loop = Loop(SimHardware(seed=7))
    loop.ref[:] = ref[0]
    loop.use(controller)
    angles, cmds = [], []
    for k in range(ref.shape[0]):
        dp = loop.step(lambda t, r, k=k: r.__setitem__(slice(None), ref[k]))
        angles.append(loop.y[Y.ANGLE])
        cmds.append(dp)
    np.testing.assert_array_equal(headless.data[:, CH["angle_rad"]], angles)
    np.testing.assert_array_equal(headless.data[:, CH["dp_cmd_kgcm2"]], cmds)


def test_runs_are_deterministic_for_a_seed() -> None:
    a = simulate_plan(StepPlan(), "pi-mbpi", seed=3).data
    b = simulate_plan(StepPlan(), "pi-mbpi", seed=3).data
    c = simulate_plan(StepPlan(), "pi-mbpi", seed=4).data
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[:, CH["p1_kgcm2"]], c[:, CH["p1_kgcm2"]])


def test_the_load_plan_changes_the_inertia_when_it_says() -> None:
    run = simulate_plan(LoadPlan(attach_at_s=1.0), "pid-zn")
    t, j = run.data[:, CH["t_s"]], run.data[:, CH["inertia_kgm2"]]
    assert np.all(j[t < 1.0] == pytest.approx(0.0085))
    assert np.all(j[t >= 1.0] == pytest.approx(0.036, rel=1e-3))


def test_the_torque_step_clamps_the_joint_and_runs_the_inner_loop() -> None:
    run = simulate_plan(TorqueStepPlan(), "pi-mbpi")
    d = run.data
    assert np.ptp(d[:, CH["angle_true_rad"]]) == 0.0
    late = d[:, CH["t_s"]] > 1.1  # settled on the 1 N·m step
    first = (d[:, CH["t_s"]] > 0.9) & (d[:, CH["t_s"]] < 1.2)
    assert np.mean(d[first, CH["torque_meas_nm"]]) == pytest.approx(1.0, abs=0.05)
    assert late.any()


def test_a_pid_cannot_run_the_torque_step() -> None:
    with pytest.raises(ValueError, match="controller"):
        simulate_plan(TorqueStepPlan(), "pid-zn")


def test_plans_default_to_the_papers_values() -> None:
    sine = parse_plan({"kind": "sine"})
    assert isinstance(sine, SinePlan)
    assert (sine.amplitude_rad, sine.omega_rad_s, sine.duration_s) == (0.15, 2.0, 10.0)
    load = parse_plan({"kind": "load"})
    assert isinstance(load, LoadPlan) and load.mass_kg == 0.8
    assert len(parse_plan({"kind": "step"}).steps) == 3  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"kind": "sine", "amplitude_rad": -1}, "amplitude_rad"),
        ({"kind": "sine", "duration_s": -1}, "duration_s"),
        ({"kind": "sine", "omega_rad_s": float("nan")}, "omega_rad_s"),
        ({"kind": "step", "steps": [[1.0, 0.1], [0.5, 0.2]]}, "steps"),
        ({"kind": "step", "steps": [[1.0, 3.0]]}, "steps"),
        ({"kind": "sine", "bogus": 1}, "bogus"),
        ({"kind": "nope"}, "kind"),
    ],
)
def test_bad_plans_are_refused_naming_the_field(data: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        parse_plan(data)


def test_pi_pi_torque_steps_run_on_the_force_sensors_and_pi_mbpi_on_the_model() -> None:
    """With a wrong model (B 20 % high) only the sensor-fed inner loop reaches the measured torque."""
    from drivers.params import JointParams

    wrong = JointParams(B=JointParams().B * 1.2)
    plan = TorqueStepPlan(steps=[(0.2, 1.0)], duration_s=1.5)
    late = slice(-400, None)
    pipi = simulate_plan(plan, "pi-pi", model=wrong).data[late]
    mbpi = simulate_plan(plan, "pi-mbpi", model=wrong).data[late]
    assert np.mean(pipi[:, CH["torque_meas_nm"]]) == pytest.approx(1.0, abs=0.03)
    assert np.mean(mbpi[:, CH["torque_est_nm"]]) == pytest.approx(1.0, abs=0.03)
    assert abs(np.mean(mbpi[:, CH["torque_meas_nm"]]) - 1.0) > 0.1  # the model's error shows
