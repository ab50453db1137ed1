"""Sweeps, robustness maps and tune on a rig's joint (--rig, --joint): the joint's plant under every
point, the controller on its model, its own noise; on the rig's first joint, what they always gave."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from app.cli import build_parser, main
from app.cli.tune import spec_from
from app.studies.tune import scenarios


def _sweep(capsys: pytest.CaptureFixture[str], data: Path, *args: str) -> list[dict[str, object]]:
    argv = ["sweep", "--plan-set", "duration_s=2", "--grid", "Kp_pos=20:40:3", "--data-dir", str(data), "--json"]
    assert main([*argv, *args]) == 0
    return sorted(json.loads(capsys.readouterr().out)["best"], key=lambda r: r["Kp_pos"])  # type: ignore[no-any-return]


def _drop_ids(rows: list[dict[str, object]]) -> list[dict[str, object]]:
    return [{k: v for k, v in r.items() if k not in ("run_id", "sim_wall_s")} for r in rows]


def test_a_sweep_on_the_first_joint_is_the_sweep_of_old(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert _drop_ids(_sweep(capsys, tmp_path, "--rig", "testbed-pair")) == _drop_ids(_sweep(capsys, tmp_path))


def test_a_sweep_point_on_a_joint_is_the_experiment_on_it(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    rows = _sweep(capsys, tmp_path, "--rig", "testbed-pair", "--joint", "second")
    argv = ["experiment", "sine", "--duration", "2", "--set", "Kp_pos=30", "--no-save", "--json"]
    assert main([*argv, "--rig", "testbed-pair", "--joint", "second"]) == 0
    second = json.loads(capsys.readouterr().out)["metrics"]["joints"]["second"]
    assert rows[1]["Kp_pos"] == 30.0 and rows[1]["max_abs_error_rad"] == second["max_abs_error_rad"]  # bit for bit
    assert rows[1]["iae"] == second["iae"]
    first = _sweep(capsys, tmp_path)
    assert rows[1]["iae"] != first[1]["iae"]  # another joint, another run


def test_tune_on_a_joint_scores_its_own_plant() -> None:
    args = build_parser().parse_args(["tune", "--rig", "testbed-pair", "--joint", "second"])
    spec = spec_from(args)
    assert spec.plant is not None and spec.plant["J"] == 0.02 and spec.noise_stream == 1
    assert spec.model is not None and spec.model["B"] == 210.0  # the controller knows the joint
    nominal = scenarios(spec.spread, spec.model, spec.plant)[0]
    assert (nominal.J, nominal.A0, nominal.B0) == (0.02, -30000.0, 210.0)
    # what the linear check judges is the plant the study simulates: the joint's r and l_max too
    assert (nominal.plant().r, nominal.plant().l_max) == (0.022, 0.25)
    assert spec_from(build_parser().parse_args(["tune"])).plant is None  # no rig: the paper's joint, as ever


def test_a_study_on_a_joint_that_is_not_there_is_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    for cmd in (["sweep", "--grid", "Kp_pos=20:40:3"], ["robustness"], ["tune"]):
        assert main([*cmd, "--rig", "testbed-pair", "--joint", "third", "--data-dir", str(tmp_path)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("softarm: error: --joint: testbed-pair has no joint 'third'") and "\n" not in err


def test_a_bad_plan_field_on_a_rig_is_one_line_as_without(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    for cmd in (["sweep", "--plan", "step", "--grid", "Kp_pos=1:2:2"], ["tune", "--budget", "5"]):
        assert main([*cmd, "--plan-set", "bogus=1", "--rig", "testbed-pair", "--data-dir", str(tmp_path)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("softarm: error: ") and "internal error" not in err and "\n" not in err


def test_a_study_holds_its_joints_angle_limit(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """A joint limited to 0.5 rad (0.45 held): tune and sweep carry the limit into every point's run
    (a point that reaches it trips there, as live), and a plan beyond it is one line naming its field."""
    lab = tmp_path / "lab.yaml"
    lab.write_text("name: lab\njoints: [{name: wrist, angle_limit_rad: 0.5}]\n")
    spec = spec_from(build_parser().parse_args(["tune", "--rig", str(lab)]))
    assert spec.limit_rad == 0.5
    argv = ["sweep", "--rig", str(lab), "--plan", "step", "--grid", "Kp_pos=20:40:2", "--data-dir", str(tmp_path)]
    assert main([*argv, "--plan-set", "steps=[[0.2, 0.48]]"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("softarm: error: steps: the reference angle reaches ±0.48 rad") and "\n" not in err
    assert "angle_limit_rad not yet taken" not in err
