"""The facts the panel takes from the server instead of copying them: labels and units in the
schema, where each preset is offered and its gains' units, sweep axes, a sweep's summary as JSON."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.control.gains import PRESETS
from app.studies.sweep import read_summary
from app.units import label_of, unit_of
from backend.typegen import openapi_schema
from tests.backend.conftest import AUTH


@pytest.mark.parametrize(
    ("name", "label", "unit"),
    [("rise_time_s", "rise time", "s"), ("overshoot_pct", "overshoot", "%"), ("omega_rad_s", "omega", "rad/s"),
     ("relay_dp_kgcm2", "relay Δp", "kg/cm²"), ("iae", "IAE", "rad·s"), ("max_abs_error_rad", "max |error|", "rad"),
     ("load_kg", "load", "kg"), ("J", "J", "kg·m²"), ("Kp_pos", "Kp_pos", "N·m/rad"), ("n_freqs", "n freqs", "")],
)  # fmt: skip
def test_a_names_unit_and_label(name: str, label: str, unit: str) -> None:
    assert (label_of(name), unit_of(name)) == (label, unit)


def test_the_schema_carries_each_fields_label_unit_and_default() -> None:
    schemas = openapi_schema()["components"]["schemas"]
    rise = schemas["RunMetrics"]["properties"]["rise_time_s"]
    assert (rise["title"], rise["x-unit"]) == ("rise time", "s")
    sine = schemas["SinePlan"]["properties"]
    assert (sine["amplitude_rad"]["x-unit"], sine["amplitude_rad"]["default"]) == ("rad", 0.15)
    assert schemas["StepPlan"]["properties"]["steps"]["x-unit"] == "t (s) : angle (rad)"  # a field's own wins
    assert schemas["TorqueStepPlan"]["properties"]["steps"]["x-unit"] == "t (s) : torque (N·m)"
    controller = schemas["ExperimentCreate"]["properties"]["controller"]
    assert "default" not in controller and controller["x-preferred"] == "pi-mbpi"  # required; proposed


def test_presets_say_where_they_are_offered_and_their_gains_units(api: TestClient) -> None:
    presets = {p["name"]: p for p in api.get("/api/controller", headers=AUTH).json()["presets"]}
    assert set(presets) == set(PRESETS)
    assert presets["off"]["offered"] == ["switch"] and presets["p-only"]["offered"] == []
    assert "switch" not in presets["pi-mbpi-paper"]["offered"] and "sweep" in presets["pi-mbpi-paper"]["offered"]
    assert presets["pi-mbpi"]["units"]["Kp_tau"] == "(kg/cm²)/(N·m)" and presets["pid"]["units"]["Kp"] == "(kg/cm²)/rad"


def test_sweep_axes_come_with_ranges_from_the_parameters(api: TestClient) -> None:
    axes = {a["key"]: a for a in api.get("/api/sweeps/axes?controller=pi-mbpi", headers=AUTH).json()}
    assert {"J", "T_C", "A", "B", "Kp_pos", "Ki_tau"} <= set(axes) and "Kp" not in axes
    assert axes["J"]["unit"] == "kg·m²" and axes["J"]["start"] < 0.0085 < axes["J"]["stop"]  # spans the paper's J
    kp = axes["Kp_pos"]
    assert (kp["kind"], kp["start"], kp["stop"]) == ("gain", 6.0, 24.0)  # the preset's 12 halved and doubled
    pid = {a["key"] for a in api.get("/api/sweeps/axes?controller=pid", headers=AUTH).json()}
    assert {"Kp", "Ki"} <= pid and "Kp_pos" not in pid
    bad = api.get("/api/sweeps/axes?controller=nope", headers=AUTH)
    assert bad.status_code == 422 and "controller" in bad.text


def test_a_sweeps_summary_as_json_has_typed_cells(api: TestClient, data_dir: Path) -> None:
    directory = data_dir / "sweeps" / "r3-typed"
    directory.mkdir(parents=True)
    (directory / "sweep.json").write_text('{"sweep_id": "r3-typed", "points": 2, "wall_s": 1.0}')
    with (directory / "summary.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["index", "Kp", "stable", "rise_time_s", "overshoot_pct"])
        w.writerow([0, 0.2, True, 0.31, ""])
        w.writerow([1, "0.4", False, "nan", 12.5])
    doc = api.get("/api/sweeps/r3-typed/summary?format=json", headers=AUTH).json()
    assert doc["columns"] == ["index", "Kp", "stable", "rise_time_s", "overshoot_pct"]
    assert doc["rows"] == [
        {"index": 0, "Kp": 0.2, "stable": True, "rise_time_s": 0.31, "overshoot_pct": None},
        {"index": 1, "Kp": 0.4, "stable": False, "rise_time_s": None, "overshoot_pct": 12.5},
    ]
    assert api.get("/api/sweeps/r3-typed/summary", headers=AUTH).text.startswith("index,Kp")  # CSV unchanged
    columns, rows = read_summary(directory / "summary.csv")
    assert columns[0] == "index" and not any(isinstance(v, float) and math.isnan(v) for r in rows for v in r.values())
    assert api.get("/api/sweeps/r3-typed/summary?format=xml", headers=AUTH).status_code == 422
