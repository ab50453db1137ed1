"""Run files: round trip, validation, atomic writes, in-place metadata updates, CSV export."""

from __future__ import annotations

import csv
import json
import re
from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path

import h5py
import numpy as np
import pytest
from pydantic import ValidationError

from app.experiments import runfile
from app.experiments.runfile import (
    ONE_JOINT_SCHEMA,
    SCHEMA_VERSION,
    RunMeta,
    export_csv,
    iter_csv,
    new_run_id,
    read_meta,
    read_run,
    read_units,
    unit_from_name,
    update_meta,
    write_run,
)

N = 2000


def make_meta(**overrides: object) -> RunMeta:
    fields: dict[str, object] = {
        "run_id": "20250101T000000Z-abcdef",
        "plan": {"kind": "step", "steps": [[0.5, 0.4]]},
        "plan_kind": "step",
        "controller": "pid-zn",
        "gains": {"Kp": 0.4, "Ki": 7.0, "Kd": 0.08},
        "plant": {"J_kgm2": 0.0085},
        "model": {"A": -23450.0},
        "seed": 7,
        "started_utc": "2025-01-01T00:00:00Z",
        "duration_s": 1.0,
        "sample_rate_hz": 2000.0,
    }
    fields.update(overrides)
    return RunMeta.model_validate(fields)


def make_channels(n: int = N) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(1)
    t = np.arange(n) / 2000.0
    return {
        "t_s": t,
        "reference_rad": np.where(t >= 0.5, 0.4, 0.0),
        "angle_rad": rng.normal(size=n),
        "velocity_rad_s": rng.normal(size=n) * 1e-300,  # tiny values survive exactly
        "dp_cmd_kgcm2": np.clip(rng.normal(size=n), -2.0, 2.0),
        "torque_est_nm": rng.normal(size=n) * 1e12,
        "inertia_kgm2": np.full(n, 0.0085),
        "fault": np.zeros(n, dtype=np.int8),  # non-float input is stored as float64
    }


def test_round_trip(tmp_path: Path) -> None:
    meta, channels = make_meta(), make_channels()
    path = write_run(tmp_path / "runs" / "a.h5", meta, channels)
    assert path.exists()
    meta2, channels2 = read_run(path)
    assert meta2 == meta
    assert list(channels2) == list(channels)
    for name, arr in channels.items():
        assert channels2[name].dtype == np.float64
        np.testing.assert_array_equal(channels2[name], arr.astype(np.float64), strict=True)
    assert read_meta(path) == meta
    with h5py.File(path, "r") as f:
        assert f.attrs["schema_version"] == ONE_JOINT_SCHEMA  # one joint: the layout older readers read
        assert json.loads(f.attrs["meta_json"])["run_id"] == meta.run_id
        assert f["signals/angle_rad"].compression is None
    assert read_units(path) == {
        "t_s": "s",
        "reference_rad": "rad",
        "angle_rad": "rad",
        "velocity_rad_s": "rad/s",
        "dp_cmd_kgcm2": "kg/cm^2",
        "torque_est_nm": "N*m",
        "inertia_kgm2": "kg*m^2",
        "fault": "",
    }


def test_t_s_is_stored_first(tmp_path: Path) -> None:
    channels = make_channels()
    reordered = {"angle_rad": channels["angle_rad"], "t_s": channels["t_s"]}
    _, back = read_run(write_run(tmp_path / "a.h5", make_meta(), reordered))
    assert list(back) == ["t_s", "angle_rad"]


@pytest.mark.parametrize(
    ("name", "unit"),
    [
        ("t_s", "s"),
        ("angle_true_rad", "rad"),
        ("velocity_rad_s", "rad/s"),
        ("p1_kgcm2", "kg/cm^2"),
        ("torque_meas_nm", "N*m"),
        ("torque_ref_nm", "N*m"),
        ("inertia_kgm2", "kg*m^2"),
        ("flags", ""),
    ],
)
def test_unit_from_name(name: str, unit: str) -> None:
    assert unit_from_name(name) == unit


def test_channel_validation_names_the_channel(tmp_path: Path) -> None:
    channels = make_channels()
    channels["p2_kgcm2"] = np.zeros(N - 1)
    with pytest.raises(ValueError, match="'p2_kgcm2' has 1999 samples"):
        write_run(tmp_path / "a.h5", make_meta(), channels)
    with pytest.raises(ValueError, match="'t_s'"):
        write_run(tmp_path / "a.h5", make_meta(), {"angle_rad": np.zeros(3)})
    with pytest.raises(ValueError, match="'angle_rad' must be 1-D"):
        write_run(tmp_path / "a.h5", make_meta(), {"t_s": np.zeros(4), "angle_rad": np.zeros((2, 2))})
    with pytest.raises(TypeError, match="'angle_rad'"):
        write_run(tmp_path / "a.h5", make_meta(), {"t_s": np.zeros(2), "angle_rad": np.zeros(2, complex)})
    with pytest.raises(ValueError, match="name"):
        write_run(tmp_path / "a.h5", make_meta(), {"t_s": np.zeros(2), "a/b": np.zeros(2)})
    assert list(tmp_path.iterdir()) == []  # nothing written, not even a temporary file


def test_crash_mid_write_leaves_old_file_and_no_temp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "a.h5"
    write_run(path, make_meta(), make_channels())
    before = path.read_bytes()

    calls = {"n": 0}
    real = runfile.unit_from_name

    def crash_on_third(name: str) -> str:
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt  # stands in for a crash half way through the signals
        return real(name)

    monkeypatch.setattr(runfile, "unit_from_name", crash_on_third)
    with pytest.raises(KeyboardInterrupt):
        write_run(path, make_meta(status="completed"), make_channels())
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["a.h5"]

    fresh = tmp_path / "b.h5"
    calls["n"] = 0
    with pytest.raises(KeyboardInterrupt):
        write_run(fresh, make_meta(), make_channels())
    assert not fresh.exists()


def test_update_meta_in_place(tmp_path: Path) -> None:
    path = write_run(tmp_path / "a.h5", make_meta(), make_channels())
    with h5py.File(path, "r") as f:
        offset = f["signals/angle_rad"].id.get_offset()
    new = update_meta(path, status="completed", metrics={"iae": 0.1, "rise_time_s": None}, duration_s=0.9)
    assert new.status == "completed"
    meta, channels = read_run(path)
    assert meta == new
    assert meta.metrics == {"iae": 0.1, "rise_time_s": None}
    np.testing.assert_array_equal(channels["angle_rad"], make_channels()["angle_rad"])
    with h5py.File(path, "r") as f:
        assert f["signals/angle_rad"].id.get_offset() == offset  # signals not rewritten

    big = [{"t_s": i * 0.01, "cmd": "set_gains", "Kp": 0.4} for i in range(5000)]  # > 64 kB of JSON
    assert update_meta(path, commands=big).commands == big
    assert read_meta(path).commands == big

    with pytest.raises(ValidationError):
        update_meta(path, status="exploded")
    with pytest.raises(ValidationError):
        update_meta(path, no_such_field=1)
    with pytest.raises(ValueError, match="run_id"):
        update_meta(path, run_id="other")
    assert read_meta(path).status == "completed"


def test_meta_validation() -> None:
    meta = make_meta(started_utc="2025-06-01T14:30:00+02:00")
    assert meta.started_utc == "2025-06-01T12:30:00.000000Z"
    assert meta.commands == [] and meta.status == "running"
    assert meta.software_version
    with pytest.raises(ValidationError, match="timezone"):
        make_meta(started_utc="2025-06-01T14:30:00")
    with pytest.raises(ValidationError, match="ISO 8601"):
        make_meta(started_utc="yesterday")
    with pytest.raises(ValidationError):
        make_meta(run_id="../escape")
    with pytest.raises(ValidationError):
        make_meta(status="paused")
    assert RunMeta.model_validate_json(meta.model_dump_json()) == meta


def test_refuses_foreign_and_newer_files(tmp_path: Path) -> None:
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = np.zeros(3)
    with pytest.raises(ValueError, match="not a softarm run file"):
        read_meta(foreign)
    path = write_run(tmp_path / "a.h5", make_meta(), make_channels())
    with h5py.File(path, "r+") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(ValueError, match="schema_version"):
        read_run(path)


def test_export_csv_exact(tmp_path: Path) -> None:
    channels = make_channels()
    channels["angle_rad"][:4] = [0.1 + 0.2, np.nan, np.inf, -0.0]
    path = write_run(tmp_path / "a.h5", make_meta(), channels)
    out = export_csv(path, tmp_path / "export" / "a.csv")
    with open(out, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == list(channels)
    assert len(rows) == N + 1
    for j, name in enumerate(rows[0]):
        back = np.array([float(r[j]) for r in rows[1:]])
        np.testing.assert_array_equal(back, channels[name].astype(np.float64))
    assert rows[1][2] == "0.30000000000000004"
    assert rows[1][1] == "0.0"
    assert "".join(iter_csv(path, chunk_rows=333)) == out.read_text()
    assert sorted(p.name for p in out.parent.iterdir()) == ["a.csv"]


def test_new_run_id() -> None:
    pattern = re.compile(r"^\d{8}T\d{6}Z-[0-9a-f]{8}$")
    ids = {new_run_id() for _ in range(1000)}
    assert len(ids) == 1000
    assert all(pattern.match(i) for i in ids)
    t0 = datetime(2025, 3, 4, 5, 6, 7, tzinfo=UTC)
    later = [new_run_id(t0 + timedelta(seconds=s)) for s in (0, 1, 59, 3600, 86400 * 40)]
    assert later == sorted(later)
    assert later[0].startswith("20250304T050607Z-")
    cest = timezone(timedelta(hours=2))
    assert new_run_id(datetime(2025, 3, 4, 7, 6, 7, tzinfo=cest)).startswith("20250304T050607Z-")
    make_meta(run_id=later[0])  # a new id is a valid RunMeta.run_id
