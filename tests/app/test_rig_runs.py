"""A rig's run kept: every joint's signals in the run file, the rig in its metadata, the metrics per
joint in the catalog's entry, CSV columns named by joint; a run file of one joint reads as before."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from app.cli import main
from app.experiments.catalog import Catalog
from app.experiments.runfile import SCHEMA_VERSION, read_joints, read_meta, read_run


def _run(capsys: pytest.CaptureFixture[str], data: Path, *args: str) -> dict[str, object]:
    assert main(["experiment", "step", "--duration", "1.0", "--json", "--data-dir", str(data), *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_a_rig_run_keeps_every_joint(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out = _run(capsys, tmp_path, "--rig", "testbed-pair", "--joint", "second")
    assert (out["rig"], out["joint"]) == ("testbed-pair", "second")
    path = Path(str(out["path"]))
    meta, joints = read_joints(path)
    assert (
        meta.joint == "second"
        and meta.rig is not None
        and [j["name"] for j in meta.rig["joints"]]
        == [
            "first",
            "second",
        ]
    )
    assert list(joints) == ["first", "second"]
    _, signals = read_run(path)  # a reader that knows no joints reads the plan's joint
    assert np.array_equal(signals["angle_rad"], joints["second"]["angle_rad"])
    assert np.all(joints["first"]["reference_rad"] == 0.0) and np.max(joints["second"]["reference_rad"]) > 0.1
    assert joints["second"]["inertia_kgm2"][0] == pytest.approx(0.02)  # the second joint's own link
    with h5py.File(path) as f:
        assert int(f.attrs["schema_version"]) == SCHEMA_VERSION == 2
        assert f["joints/first/angle_rad"].attrs["unit"] == "rad"
    entry = Catalog(tmp_path).get(str(out["run_id"]))
    assert entry is not None and set(entry.metrics["joints"]) == {"first", "second"}  # type: ignore[arg-type]
    assert entry.metrics["overshoot_pct"] == entry.metrics["joints"]["second"]["overshoot_pct"]  # type: ignore[index]
    assert main(["runs", "list", "--joint", "second", "--json", "--data-dir", str(tmp_path)]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [(r["run_id"], r["joint"]) for r in listed] == [(out["run_id"], "second")]
    assert main(["runs", "list", "--joint", "first", "--json", "--data-dir", str(tmp_path)]) == 0
    assert json.loads(capsys.readouterr().out) == []


def test_a_rig_runs_csv_names_each_column_by_its_joint(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out = _run(capsys, tmp_path, "--rig", "testbed-pair")
    csv = tmp_path / "run.csv"
    assert main(["runs", "export", str(out["run_id"]), "--data-dir", str(tmp_path), "--out", str(csv)]) == 0
    header, first_row = csv.read_text().splitlines()[:2]
    names = header.split(",")
    assert names[0] == "t_s" and "first_angle_rad" in names and "second_angle_rad" in names
    assert names.count("t_s") == 1 and len(first_row.split(",")) == len(names)
    _, joints = read_joints(Path(str(out["path"])))
    assert float(first_row.split(",")[names.index("second_angle_rad")]) == joints["second"]["angle_rad"][0]


def test_a_run_of_one_joint_is_written_and_read_as_before(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out = _run(capsys, tmp_path)
    path = Path(str(out["path"]))
    with h5py.File(path) as f:
        assert int(f.attrs["schema_version"]) == 1 and "joints" not in f  # older readers read it
    assert "rig" not in out and read_meta(path).rig is None
    meta, joints = read_joints(path)
    assert list(joints) == [""] and meta.joint is None
    header = tmp_path / "x.csv"
    assert main(["runs", "export", str(out["run_id"]), "--data-dir", str(tmp_path), "--out", str(header)]) == 0
    assert header.read_text().splitlines()[0].split(",")[:3] == ["t_s", "reference_rad", "angle_rad"]


def test_critical_gain_on_a_rig_of_several_joints_is_one_clear_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code = main(["experiment", "critical-gain", "--rig", "testbed-pair", "--no-save", "--data-dir", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("softarm: error: critical-gain: ") and "\n" not in err


def test_every_plan_runs_on_a_rig_and_the_held_joints_are_judged_on_tracking(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A held joint ran no plan: its metrics are how it tracked its reference (the relay's estimate of
    a joint that never swung divided by zero)."""
    for plan in ("relay", "load", "sine", "torque-step", "pcu-steps"):
        assert main(["experiment", plan, "--no-save", "--json", "--rig", "testbed-pair"]) == 0
        held = json.loads(capsys.readouterr().out)["metrics"]["joints"]["second"]
        assert "iae" in held and "K_crit" not in held and "T_T_s" not in held, plan


def test_a_run_that_names_no_rig_stores_no_rig_fields(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """Readers from before rigs refuse fields they do not know: a run without --rig has none of them."""
    with_rig = _run(capsys, tmp_path, "--rig", "testbed")
    without = _run(capsys, tmp_path)
    with h5py.File(Path(str(without["path"]))) as f:
        assert not {"rig", "joint"} & set(json.loads(f.attrs["meta_json"]))
    meta = read_meta(Path(str(with_rig["path"])))  # named: recorded, one joint or many
    assert meta.rig is not None and meta.rig["name"] == "testbed" and meta.joint == "joint"


def test_a_held_joint_runs_on_its_calibration_profile(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """A rig whose second joint names a calibration profile: while a plan runs on the first, the
    second holds on that profile's model (its commands differ from those on its description's
    model); a profile that is not there is one line naming the joint's field, nothing written."""
    from app.ident.profiles import new_profile, save_profile
    from drivers.params import JointParams

    model = JointParams(A=-20000.0, B=150.0, r=0.022, l_max=0.25, J=0.02)  # the second's geometry, softer muscles
    identified = {"params": {"A": {"value": -20000.0, "stderr": 0.0, "ci95": [-2e4, -2e4]}}, "runs": [], "fit_pct": {}}
    profile = new_profile(identified, model, "pair")
    save_profile(tmp_path, profile)
    base = ("name: cal\njoints:\n  - name: first\n  - name: second\n"
            "    plant: {A: -30000.0, B: 210.0, r: 0.022, l_max: 0.25, J: 0.02}\n")  # fmt: skip
    plain, calibrated, missing = (tmp_path / f"{n}.yaml" for n in ("plain", "calibrated", "missing"))
    plain.write_text(base)
    calibrated.write_text(base + f"    calibration: {profile.id}\n")
    missing.write_text(base + "    calibration: 20250101T000000Z-deadbeef\n")
    runs = []
    for rig in (plain, calibrated):
        out = _run(capsys, tmp_path, "--rig", str(rig), "--controller", "pi-mbpi", "--seed", "3")
        runs.append(read_joints(Path(str(out["path"])))[1]["second"]["dp_cmd_kgcm2"])
    assert not np.array_equal(runs[0], runs[1])
    assert main(["experiment", "step", "--rig", str(missing), "--no-save", "--data-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("softarm: error: joints.second.calibration: ") and err.count("\n") == 1, err
