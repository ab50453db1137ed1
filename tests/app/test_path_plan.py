"""The joint-space path plan: minimum-jerk segments through waypoints, a column per joint; headless
on one joint and on a rig's joints at once, each as it runs alone; its inputs checked."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.channels import CH
from app.cli import main
from app.control.layout import R
from app.experiments.plans import PathPlan, parse_plan
from app.experiments.runfile import read_joints
from app.experiments.runner import RigJointRun, simulate_plan, simulate_rig_plan
from app.rigs.store import load_rig

PAIR = load_rig("testbed-pair", None)
TWO = {"kind": "path", "joints": ["second", "first"], "duration_s": 4.0,
       "waypoints": [{"t_s": 1.0, "angles_rad": [0.3, -0.2]}, {"t_s": 3.0, "angles_rad": [0.0, 0.1]}]}  # fmt: skip


def test_each_segment_is_minimum_jerk_at_rest_at_its_waypoints() -> None:
    """q(t) = q0 + Δ (10 s³ − 15 s⁴ + 6 s⁵): the waypoint's angle at its time, velocity and acceleration
    0 there, the midpoint halfway with the peak velocity 1.875 Δ/T; held after the last."""
    plan = PathPlan(duration_s=4.0, waypoints=[{"t_s": 1.0, "angles_rad": [0.4]}, {"t_s": 3.0, "angles_rad": [-0.2]}])
    t = np.array([0.0, 0.5, 1.0, 2.0, 3.0, 3.5])
    ref = plan.reference(t)
    np.testing.assert_allclose(ref[:, R.ANGLE], [0.0, 0.2, 0.4, 0.1, -0.2, -0.2], atol=1e-12)
    np.testing.assert_allclose(ref[[0, 2, 4, 5], R.VEL], 0.0, atol=1e-12)
    np.testing.assert_allclose(ref[[0, 2, 4, 5], R.ACC], 0.0, atol=1e-12)
    assert ref[1, R.VEL] == pytest.approx(1.875 * 0.4 / 1.0) and ref[3, R.VEL] == pytest.approx(1.875 * -0.6 / 2.0)
    dense = plan.reference(np.arange(0, 4.0, 0.0005))  # continuous: no step anywhere
    assert np.max(np.abs(np.diff(dense[:, R.ANGLE]))) < 1e-3


def test_a_path_on_one_joint_is_tracked_headless() -> None:
    run = simulate_plan(PathPlan(), "pi-mbpi", seed=2)
    err = run.data[:, CH["reference_rad"]] - run.data[:, CH["angle_rad"]]
    assert np.max(np.abs(err)) < 0.03 and abs(run.data[-1, CH["angle_rad"]]) < 0.01


def test_a_path_over_two_joints_drives_each_as_it_runs_alone() -> None:
    """On the pair, the second and the first through their own waypoints at once: each joint's run
    equals, bit for bit, its own column as a one-joint path on that joint alone (its plant, model,
    noise stream)."""
    plan = parse_plan(TWO)
    assert isinstance(plan, PathPlan)
    joints = [RigJointRun(j.name, j.plant, j.controller_model(), True, k, j.angle_limit_rad, plan.joints.index(j.name))
              for j, k in zip(PAIR.joints, PAIR.noise_streams(), strict=True)]  # fmt: skip
    runs = simulate_rig_plan(plan, joints, "pi-mbpi", seed=4)
    for jr, run in zip(joints, runs, strict=True):
        c = plan.joints.index(jr.name)
        own = PathPlan(
            duration_s=4.0, waypoints=[{"t_s": p.t_s, "angles_rad": [p.angles_rad[c]]} for p in plan.waypoints]
        )
        alone = simulate_plan(own, "pi-mbpi", plant=jr.plant, model=jr.model, seed=4, stream=jr.stream)
        np.testing.assert_array_equal(run.data, alone.data)
        assert run.data[2000, CH["reference_rad"]] == pytest.approx(plan.waypoints[0].angles_rad[c])


def test_the_cli_runs_a_path_on_a_rig_and_keeps_every_joint(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    args = ["experiment", "path", "--rig", "testbed-pair", "--json", "--data-dir", str(tmp_path),
            "--set", f"joints={json.dumps(TWO['joints'])}", "--set", f"waypoints={json.dumps(TWO['waypoints'])}",
            "--duration", "4"]  # fmt: skip
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["joint"] == "second" and set(out["metrics"]["joints"]) == {"first", "second"}
    assert all(m["max_abs_error_rad"] < 0.03 for m in out["metrics"]["joints"].values())
    _, joints = read_joints(Path(out["path"]))
    assert joints["first"]["reference_rad"][6000] == pytest.approx(0.1)  # held at its last waypoint


@pytest.mark.parametrize(
    ("sets", "message"),
    [
        (
            ['joints=["second","third"]', 'waypoints=[{"t_s":1,"angles_rad":[0.1,0.1]}]'],
            "plan.joints.1: testbed-pair has no joint 'third'; its joints: first, second",
        ),
        (
            ['joints=["second"]', 'waypoints=[{"t_s":1,"angles_rad":[0.1,0.2]}]'],
            "waypoints.0.angles_rad: one angle per joint the path drives (1; got 2)",
        ),
        (
            ['waypoints=[{"t_s":2,"angles_rad":[0.1]},{"t_s":1,"angles_rad":[0.1]}]'],
            "waypoints.1.t_s: times must increase (1 after 2)",
        ),
        (
            ['joints=["second","second"]', 'waypoints=[{"t_s":1,"angles_rad":[0.1,0.1]}]'],
            "joints: each joint once (got second, second)",
        ),
    ],
)
def test_a_bad_path_is_one_line_naming_its_field(capsys: pytest.CaptureFixture[str], sets: list[str],
                                                  message: str) -> None:  # fmt: skip
    argv = ["experiment", "path", "--rig", "testbed-pair", "--no-save"]
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


def test_a_segment_shorter_than_an_outer_tick_is_refused() -> None:
    with pytest.raises(ValueError, match=r"waypoints.1.t_s: a segment lasts 0.005 s at least"):
        parse_plan(
            {"kind": "path", "waypoints": [{"t_s": 1.0, "angles_rad": [0.1]}, {"t_s": 1.001, "angles_rad": [0.2]}]}
        )
    with pytest.raises(ValueError, match=r"waypoints.0.t_s: a segment lasts 0.005 s at least"):
        parse_plan({"kind": "path", "waypoints": [{"t_s": 1e-200, "angles_rad": [0.1]}]})
