"""The `softarm` command line as scripts use it: real subprocesses, real files on disk."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

pytestmark = pytest.mark.system

SOFTARM = str(Path(sys.executable).parent / "softarm")
METRIC_NAMES = {
    "rise_time_s",
    "overshoot_pct",
    "settling_time_s",
    "steady_state_error_rad",
    "iae",
    "ise",
    "itae",
    "max_abs_error_rad",
    "rms_error_rad",
    "phase_lag_deg",
    "saturation_fraction",
}


def softarm(*args: str, data_dir: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "SOFTARM_DATA_DIR": str(data_dir)}
    return subprocess.run([SOFTARM, *args], capture_output=True, text=True, env=env, timeout=300)


def test_experiment_json_contract(tmp_path: Path) -> None:
    r = softarm("experiment", "sine", "--controller", "pi-mbpi", "--seed", "4", "--json", data_dir=tmp_path)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out) == {"run_id", "plan", "controller", "metrics", "wall_s", "realtime_factor", "path"}
    assert out["plan"]["kind"] == "sine" and out["controller"] == "pi-mbpi"
    assert set(out["metrics"]) >= METRIC_NAMES
    assert out["metrics"]["phase_lag_deg"] is not None
    assert Path(out["path"]).is_file() and Path(out["path"]).is_relative_to(tmp_path)


def test_set_takes_gains_and_plan_fields(tmp_path: Path) -> None:
    r = softarm(
        "experiment",
        "step",
        "--controller",
        "pid",
        "--set",
        "Kp=0.8",
        "--set",
        "steps=[[0.2,0.3]]",
        "--duration",
        "2",
        "--json",
        "--no-save",
        data_dir=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["plan"]["steps"] == [[0.2, 0.3]] and out["plan"]["duration_s"] == 2.0
    assert out["path"] is None
    assert len(out["metrics"]["segments"]) == 1


def test_analyze_reproduces_the_papers_hurwitz_matrix(tmp_path: Path) -> None:
    """NOTES item 4: with B r ≈ 2.54 the paper's own coefficients and H2, H3."""
    r = softarm("analyze", "--controller", "pi-mbpi-paper", "--plant", "B=133.6", "--json", data_dir=tmp_path)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for got, notes in zip(out["char_poly"], [0.00145, 0.0107, 1.655, 9.48, 103.6, 203.2], strict=True):
        assert got == pytest.approx(notes, rel=0.02)
    assert out["hurwitz_minors"][1] == pytest.approx(0.00394, rel=0.02)
    assert out["hurwitz_minors"][2] == pytest.approx(0.0287, rel=0.02)
    assert out["stable"] is True
    assert {"T_J_s", "zeta", "K_J", "T_L_s", "T_A_s", "TL_over_TA", "controllability", "poles"} <= set(out)
    assert "chr-setpoint-0-PID" in out["tuning"] or any(k.startswith("chr") for k in out["tuning"])


def test_analyze_refuses_unstable_gains_only_by_verdict(tmp_path: Path) -> None:
    r = softarm(
        "analyze",
        "--controller",
        "pi-mbpi",
        "--set",
        "Kp_pos=100",
        "--set",
        "Kp_tau=0.01",
        "--set",
        "Kd_pos=0",
        "--json",
        data_dir=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["stable"] is False and max(re for re, _ in out["poles"]) > 0


def test_runs_list_show_export(tmp_path: Path) -> None:
    run = json.loads(softarm("experiment", "step", "--controller", "pid-chr", "--json", data_dir=tmp_path).stdout)
    listed = json.loads(softarm("runs", "list", "--json", data_dir=tmp_path).stdout)
    assert [r["run_id"] for r in listed] == [run["run_id"]]
    assert listed[0]["metrics"]["rise_time_s"] == run["metrics"]["rise_time_s"]
    assert json.loads(softarm("runs", "list", "--controller", "pi-mbpi", "--json", data_dir=tmp_path).stdout) == []
    shown = json.loads(softarm("runs", "show", run["run_id"], "--json", data_dir=tmp_path).stdout)
    assert shown["meta"]["gains"]["Kp"] == 0.2
    csv_path = tmp_path / "out.csv"
    r = softarm("runs", "export", run["run_id"], "--format", "csv", "--out", str(csv_path), data_dir=tmp_path)
    assert r.returncode == 0, r.stderr
    header = csv_path.read_text().splitlines()[0]
    assert header.split(",")[0] == "t_s" and "angle_rad" in header
    assert len(csv_path.read_text().splitlines()) == 1 + 16000
    h5_path = tmp_path / "copy.h5"
    assert (
        softarm(
            "runs", "export", run["run_id"], "--format", "hdf5", "--out", str(h5_path), data_dir=tmp_path
        ).returncode
        == 0
    )
    with h5py.File(h5_path) as f:
        assert f["signals/angle_rad"].shape == (16000,)
    missing = softarm("runs", "show", "nope", data_dir=tmp_path)
    assert missing.returncode == 2 and "run_id" in missing.stderr
