"""What each law reads (app.control.laws.sensors_read), checked against the compiled laws themselves:
a sensor a law does not read can be as noisy as one likes and its commands do not change, bit for bit;
one it reads changes it. A rig joint without a sensor a controller reads is refused in one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.control.gains import PRESETS, resolve
from app.control.laws import LAWS, sensors_read
from app.experiments.plans import StepPlan, TorqueStepPlan
from app.experiments.program import apply_plan_gains, plan_law
from app.experiments.runner import simulate_plan
from drivers.sim.params import PlantParams

NOISY = {"pressure": {"pressure_noise": 0.2}, "force": {"force_noise": 30.0}, "encoder": {"encoder_steps": 200}}
CASES = [
    (name, plan)
    for name in ("pid", "pi-pi", "pi-mbpi", "pi-mbpi-adaptive", "torque", "p-only")
    for plan in (StepPlan(duration_s=0.6), TorqueStepPlan(duration_s=0.4))
    if plan.kind != "torque-step" or LAWS[PRESETS[name].law].torque_loop
]  # a torque plan only for a law with a torque loop


def _reads(controller: str, plan: object, gains: dict[str, object] | None = None) -> tuple[str, ...]:
    spec, g_model = resolve(controller, gains)
    prog = plan.program()  # type: ignore[attr-defined]
    law, on_sensors = plan_law(prog, spec.law)
    g = g_model.to_vector()
    apply_plan_gains(prog, g, on_sensors)
    return sensors_read(law, g)


@pytest.mark.parametrize(("controller", "plan"), CASES, ids=lambda c: f"plan={c.kind}" if hasattr(c, "kind") else c)
def test_a_law_reads_what_its_descriptor_says_and_nothing_else(controller: str, plan: object) -> None:
    reads = _reads(controller, plan)
    base = simulate_plan(plan, controller, seed=4).channels()["dp_cmd_kgcm2"]  # type: ignore[arg-type]
    for sensor, noisy in NOISY.items():
        if sensor == "encoder" and (controller == "torque" or getattr(plan, "kind", "") == "torque-step"):
            continue  # the torque loop's joint stays where it is (clamped, or at 0 N·m): one angle at any resolution
        run = simulate_plan(plan, controller, plant=PlantParams(**noisy), seed=4)  # type: ignore[arg-type]
        same = np.array_equal(run.channels()["dp_cmd_kgcm2"], base)
        assert same is (sensor not in reads), (controller, sensor, reads)


def test_the_gains_that_choose_a_source_choose_the_sensor() -> None:
    step = StepPlan(duration_s=0.6)
    assert _reads("torque", step, {"feedback": "sensors"}) == ("encoder", "force")
    assert _reads("torque", step, {"feedback": "model"}) == ("encoder", "pressure")
    assert "force" in _reads("pi-mbpi-adaptive", step, {"adapt_sensors": 1})
    assert sensors_read(PRESETS["off"].law, resolve("off")[1].to_vector()) == ()


@pytest.mark.parametrize(
    ("controller", "plan", "missing"),
    [("pi-pi", "step", "force"), ("pi-mbpi", "torque-step", "pressure"), ("pid", "sine", "encoder")],
)
def test_a_joint_without_a_sensor_its_controller_reads_is_refused(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, controller: str, plan: str, missing: str
) -> None:
    rig = tmp_path / "lab.yaml"
    rig.write_text(f"name: lab\njoints: [{{name: a, sensors: {{{missing}: false}}}}]\n")
    for cmd in (["experiment", plan, "--no-save"], ["sweep", "--plan", plan if plan != "torque-step" else "step",
                                                     "--grid", "Kp=0.3:0.5:2"]):  # fmt: skip
        if cmd[0] == "sweep" and (plan == "torque-step" or controller != "pid"):
            continue
        code = main([*cmd, "--controller", controller, "--rig", str(rig), "--data-dir", str(tmp_path)])
        err = capsys.readouterr().err.strip()
        assert code == 2 and err.startswith(f"softarm: error: --controller: {controller} (") and "\n" not in err
        assert f"sensors.{missing}: false" in err
    assert main(["experiment", "open-loop-step", "--no-save", "--rig", str(rig), "--data-dir", str(tmp_path)]) == 0


def test_the_joints_that_hold_are_checked_too(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    rig = tmp_path / "pair.yaml"
    rig.write_text("name: pair\njoints: [{name: a}, {name: b, sensors: {force: false}}]\n")
    assert main(["experiment", "step", "--joint", "a", "--controller", "pi-pi", "--no-save", "--rig", str(rig)]) == 2
    err = capsys.readouterr().err.strip()
    assert "pi-pi (holding) reads the joint's force sensors; joint b has none" in err
    assert main(["experiment", "step", "--joint", "a", "--controller", "pi-mbpi", "--no-save", "--rig", str(rig)]) == 0


def test_the_control_process_refuses_a_starting_controller_a_joint_cannot_run(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """Checked before anything starts: no process, no segment (the loop refuses it too: test_rig_loop)."""
    rig = tmp_path / "pair.yaml"
    rig.write_text("name: pair\njoints: [{name: a}, {name: b, sensors: {force: false}}]\n")
    assert main(["control", "--rig", str(rig), "--controller", "pi-pi", "--name", "never-started", "--no-rt"]) == 2
    err = capsys.readouterr().err.strip()
    assert "pi-pi (holding) reads the joint's force sensors; joint b has none" in err and "\n" not in err
