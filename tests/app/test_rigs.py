"""Rig descriptions: the shipped testbed is today's defaults, a bad field is one line naming it,
and `softarm rigs` lists and shows them as the file a lab copies."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from app.cli import main
from app.rigs.model import MAX_JOINTS, Rig, parse_rig
from app.rigs.store import list_rigs, load_rig, load_rig_file
from drivers.params import JointParams
from drivers.sim.params import PlantParams


def test_the_shipped_testbed_is_one_joint_with_the_papers_parameters() -> None:
    rig = load_rig(None, None)
    assert rig.name == "testbed" and [j.name for j in rig.joints] == ["joint"]
    joint = rig.joints[0]
    assert joint.plant == PlantParams() and joint.controller_model() == JointParams()
    assert joint.limit_rad() == PlantParams().angle_limit_rad and rig.channels() == [0]


def test_the_pair_is_the_testbed_joint_and_a_heavier_one() -> None:
    pair = load_rig("testbed-pair", None)
    first, second = pair.joints
    assert first.plant == load_rig("testbed", None).joints[0].plant
    assert second.plant.J > first.plant.J and (second.plant.A, second.plant.l_max) != (first.plant.A, first.plant.l_max)
    second.plant.to_array()  # the simulator can run it: eq. 1's muscle fit exists for its A and B
    assert pair.channels() == [0, 1] and pair.joint("second") is second and pair.joint(None) is first


def _doc(**joint: object) -> dict[str, object]:
    return {"name": "lab-rig", "joints": [{"name": "a"}, {"name": "b", **joint}]}


@pytest.mark.parametrize(
    ("doc", "named"),
    [
        (_doc(plant={"J": -1.0}), "joints.1.plant.J"),
        (_doc(plant={"J": True}), "joints.1.plant.J"),
        (_doc(model={"Z": 1.0}), "model: Z is no parameter"),
        (_doc(model={"T_C": 99.0}), "joints.1: model.T_C: Input should be less than or equal to 10"),
        (_doc(angle_limit_rad=3.0), "angle_limit_rad: beyond the muscles' own limit"),
        (_doc(channel=0), "joints.1.channel: 0 is joint 0's channel too"),
        (_doc(sensors={"encoder": "yes"}), "joints.1.sensors.encoder"),
        (_doc(colour="red"), "joints.1.colour"),
        ({"name": "lab-rig", "joints": [{"name": "a"}, {"name": "a"}]}, "joints.1.name: 'a' is the name of joint 0"),
        ({"name": "Lab Rig", "joints": [{"name": "a"}]}, "name"),
        ({"name": "lab-rig", "joints": []}, "joints"),
        ({"name": "lab-rig", "joints": [{"name": f"j{i}"} for i in range(MAX_JOINTS + 1)]}, "joints"),
        ({"name": "lab-rig", "joints": [{"name": "a"}], "testbed": {"port": 70000}}, "testbed.port"),
    ],
)
def test_a_bad_field_is_one_line_naming_it(doc: dict[str, object], named: str) -> None:
    with pytest.raises(ValueError, match=r"^rig: ") as info:
        parse_rig(doc)
    assert named in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("text", "said"),
    [
        ("name: a\nname: b\njoints: [{name: a}]\n", "the key 'name' is given twice"),
        ("- a list\n", "a rig is a mapping with name and joints"),
        ("name: [unclosed\n", "not valid YAML at line"),
    ],
)
def test_a_bad_file_is_one_line_naming_the_file(tmp_path: Path, text: str, said: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=said) as info:
        load_rig_file(path)
    assert str(path) in str(info.value)


def test_the_labs_rigs_are_listed_after_the_shipped_ones_and_a_bad_one_says_why(tmp_path: Path) -> None:
    rigs = tmp_path / "rigs"
    rigs.mkdir()
    (rigs / "bench.yaml").write_text("name: bench\njoints: [{name: wrist}]\n")
    (rigs / "testbed.yaml").write_text("name: testbed\njoints: [{name: x}]\n")
    (rigs / "broken.yaml").write_text("name: broken\njoints: [{name: x, plant: {J: 0}}]\n")
    (rigs / "other.yaml").write_text("name: not-other\njoints: [{name: x}]\n")
    entries = {(e.name, e.source): e for e in list_rigs(tmp_path)}
    assert list(entries)[:2] == [("testbed", "shipped"), ("testbed-pair", "shipped")]
    assert entries["bench", "lab"].rig is not None and load_rig("bench", tmp_path).joints[0].name == "wrist"
    assert "already a rig's name" in (entries["testbed", "lab"].error or "")
    assert "joints.0.plant.J" in (entries["broken", "lab"].error or "")
    assert "name the file after the rig" in (entries["not-other", "lab"].error or "")
    with pytest.raises(ValueError, match=r"--rig: .*joints.0.plant.J"):
        load_rig("broken", tmp_path)
    with pytest.raises(ValueError, match=r"--rig: no rig 'nope'; the rigs: testbed, testbed-pair, bench"):
        load_rig("nope", tmp_path)


def test_rigs_show_prints_the_file_a_lab_copies_and_it_reads_back_as_the_same_rig(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["rigs", "show", "testbed-pair", "--data-dir", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    copy = tmp_path / "rigs" / "mine.yaml"
    copy.parent.mkdir()
    copy.write_text(text.replace("name: testbed-pair", "name: mine", 1))
    mine = load_rig("mine", tmp_path)
    assert mine.model_copy(update={"name": "testbed-pair"}) == load_rig("testbed-pair", None)
    assert main(["rigs", "show", str(copy), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["name"] == "mine" and [j["name"] for j in doc["joints"]] == ["first", "second"]
    assert doc["joints"][1]["plant"]["J"] == 0.02 and Rig.model_validate(doc) == mine


def test_rigs_lists_every_rig_and_a_bad_name_is_a_usage_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["rigs", "--json", "--data-dir", str(tmp_path)]) == 0
    listed = json.loads(capsys.readouterr().out)["rigs"]
    assert [(r["name"], r["joints"]) for r in listed] == [("testbed", ["joint"]), ("testbed-pair", ["first", "second"])]
    assert main(["rigs", "--data-dir", str(tmp_path)]) == 0 and "testbed-pair" in capsys.readouterr().out
    assert main(["rigs", "show", "nope", "--data-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("softarm: error: NAME|FILE: no rig 'nope'") and "\n" not in err


def _experiment(capsys: pytest.CaptureFixture[str], *args: str) -> dict[str, object]:
    assert main(["experiment", "step", "--duration", "1.0", "--no-save", "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)["metrics"]


def test_an_experiment_runs_on_the_rigs_joint(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """--rig testbed is today's run bit for bit; --joint second runs the pair with the plan on that
    joint (its plant, the controller knowing it) while the first holds: the metrics are the second's,
    each joint's under joints.<name>, and the second's are those of a rig of that joint alone."""
    today = _experiment(capsys)
    assert _experiment(capsys, "--rig", "testbed") == today
    pair = _experiment(capsys, "--rig", "testbed-pair", "--joint", "second")
    joints = pair.pop("joints")
    assert isinstance(joints, dict) and list(joints) == ["first", "second"] and joints["second"] == pair
    assert pair != today and joints["first"]["overshoot_pct"] is None  # the first held: no step to judge
    alone = tmp_path / "second.yaml"
    second = load_rig("testbed-pair", None).joints[1]
    doc = {"name": "second-alone", "joints": [{**second.model_dump(mode="json"), "noise_stream": 1}]}
    alone.write_text(json.dumps(doc))
    by_itself = _experiment(capsys, "--rig", str(alone))
    assert by_itself.pop("joints") == {"second": pair} and by_itself == pair  # bit for bit


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (
            ["--rig", "testbed-pair", "--joint", "third"],
            "--joint: testbed-pair has no joint 'third'; its joints: first, second",
        ),
        (["--rig", "nope"], "--rig: no rig 'nope'"),
        (["--joint", "second"], "--joint: testbed has no joint 'second'; its joints: joint"),
    ],
)
def test_a_rig_or_joint_that_is_not_there_is_a_usage_error(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, args: list[str], said: str
) -> None:
    assert main(["experiment", "step", "--no-save", "--data-dir", str(tmp_path), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"softarm: error: {said}") and "\n" not in err
    assert main(["analyze", "--data-dir", str(tmp_path), *args]) == 2
    assert capsys.readouterr().err.strip().startswith(f"softarm: error: {said}")


def test_a_broken_file_claiming_a_rigs_name_does_not_hide_the_rig(tmp_path: Path) -> None:
    rigs = tmp_path / "rigs"
    rigs.mkdir()
    (rigs / "x.yaml").write_text("name: x\njoints: [{name: a}]\n")
    (rigs / "y.yaml").write_text("name: x\njoints: [{name: b}]\n")  # claims x's name: listed with its reason
    (rigs / "testbed.yaml").write_text("name: testbed\njoints: [{name: c}]\n")
    assert load_rig("x", tmp_path).joints[0].name == "a"
    assert load_rig("testbed", tmp_path).joints[0].name == "joint"  # the shipped one
    assert [e.error is not None for e in list_rigs(tmp_path) if e.name == "x"] == [False, True]


@pytest.mark.parametrize("limit", [0.0, 0.03, 0.05, 0.09])
def test_a_joint_limit_leaves_room_inside_the_loops_margin(limit: float) -> None:
    """The loop keeps 0.05 rad inside a limit: one at or under it would trip the joint at rest."""
    with pytest.raises(ValueError, match=r"joints\.1\.angle_limit_rad"):
        parse_rig(_doc(angle_limit_rad=limit))


def test_what_a_command_does_not_take_of_a_rig_it_says(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lab = tmp_path / "lab.yaml"
    lab.write_text("name: lab\njoints: [{name: a, channel: 3, sensors: {force: false}}]\ntestbed: {port: 48000}\n")
    assert main(["experiment", "step", "--duration", "0.1", "--no-save", "--json", "--rig", str(lab)]) == 0
    err = capsys.readouterr().err  # the experiment checks the sensors (its controller reads none it lacks)
    assert "softarm: note: rig lab, joint a: channel, testbed not yet taken here" in err
    assert main(["analyze", "--rig", str(lab), "--json"]) == 0
    assert "softarm: note: rig lab, joint a: sensors, channel, testbed not yet taken here" in capsys.readouterr().err


def test_a_headless_run_holds_the_joints_angle_limit(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """As the live loop: a plan beyond the joint's angle_limit_rad (less the margin) is refused in one
    line naming its field, and a run that reaches the limit trips there."""
    from app.control.layout import Fault

    lab = tmp_path / "lab.yaml"
    lab.write_text("name: lab\njoints: [{name: a, angle_limit_rad: 0.3}]\n")
    assert main(["experiment", "step", "--no-save", "--rig", str(lab)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("softarm: error: steps: the reference angle reaches ±0.4 rad") and "\n" not in err
    assert "within ±0.25 rad (joint a's angle_limit_rad less the loop's margin)" in err
    assert main(["experiment", "sine", "--set", "amplitude_rad=0.2", "--no-save", "--json", "--rig", str(lab)]) == 0
    assert "angle_limit_rad" not in capsys.readouterr().err  # taken, so no note says otherwise
    out = tmp_path / "data"
    assert main(["experiment", "open-loop-step", "--json", "--data-dir", str(out), "--rig", str(lab)]) == 0
    from app.experiments.runfile import read_run

    _, signals = read_run(json.loads(capsys.readouterr().out)["path"])
    assert signals["fault"].max() == Fault.ANGLE_LIMIT and abs(signals["angle_rad"]).max() < 0.3  # tripped, held
    assert main(["experiment", "open-loop-step", "--json", "--data-dir", str(out)]) == 0  # the paper's joint: free
    _, free = read_run(json.loads(capsys.readouterr().out)["path"])
    assert free["fault"].max() == 0.0 and abs(free["angle_rad"]).max() > 0.3


def test_two_joints_drawing_one_noise_are_refused() -> None:
    with pytest.raises(ValueError, match=r"joints\.1\.noise_stream: 0 is joint 0's noise stream too"):
        parse_rig({"name": "x", "joints": [{"name": "a"}, {"name": "b", "noise_stream": 0}]})
    assert parse_rig({"name": "x", "joints": [{"name": "a", "noise_stream": 1}, {"name": "b", "noise_stream": 0}]})
