"""Calibration profiles over REST: listed, shown, put in force (leased, audited, gated), refused cleanly."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.ident.profiles import new_profile, save_profile
from drivers.params import PARAM_UNITS, JointParams
from tests.backend.conftest import AUTH, lease_headers

CALIBRATED = JointParams(A=-21000.0, B=165.0, D=0.13, J=0.009, T_C=0.19)
IDENTIFIED = {"params": {"B": {"value": 165.0, "stderr": 0.5, "ci95": [164.0, 166.0]}}, "runs": ["r1", "r2"],
              "fit_pct": {"angle_rad": 99.0}, "validation_fit_pct": {"angle_rad": 98.5}, "warnings": []}  # fmt: skip


def profile(data_dir: Path, model: JointParams = CALIBRATED, rig: str = "lab-2") -> str:
    p = new_profile(IDENTIFIED, model, rig)
    save_profile(data_dir, p)
    return p.id


@pytest.fixture
def restore(api: TestClient):
    yield
    h = lease_headers(api, "cleanup")
    api.put("/api/controller/mode", headers=h, json={"mode": "off"})
    assert api.put("/api/calibration", headers=h, json={"profile_id": None}).status_code == 200


def test_profiles_are_listed_and_shown(api: TestClient, data_dir: Path) -> None:
    pid = profile(data_dir)
    listed = api.get("/api/calibrations", headers=AUTH).json()
    assert [p["id"] for p in listed] == [pid] and listed[0]["rig"] == "lab-2"
    shown = api.get(f"/api/calibrations/{pid}", headers=AUTH).json()
    assert shown["model"]["B"] == 165.0 and shown["params"]["B"]["ci95"] == [164.0, 166.0]
    assert shown["units"] == {name: PARAM_UNITS[name] for name in shown["params"]}  # the one table's
    assert api.get("/api/calibrations/nope", headers=AUTH).status_code == 404
    assert api.get("/api/calibrations/..", headers=AUTH).status_code in (404, 422)
    (data_dir / "calibrations" / "broken.json").write_text('{"id": "broken", "model": {"A": 1e999}}')
    assert [p["id"] for p in api.get("/api/calibrations", headers=AUTH).json()] == [pid]
    assert api.get("/api/calibrations", headers={}).status_code == 401


def test_a_profile_goes_in_force_leased_audited_and_back(api: TestClient, data_dir: Path, restore) -> None:
    pid = profile(data_dir)
    assert api.get("/api/calibration", headers=AUTH).json() == {"calibration": None,
                                                                "model": JointParams().model_dump()}  # fmt: skip
    assert api.put("/api/calibration", headers=AUTH, json={"profile_id": pid}).status_code in (401, 403, 428)
    h = lease_headers(api)
    r = api.put("/api/calibration", headers=h, json={"profile_id": pid})
    assert r.status_code == 200, r.text
    assert r.json() == {"calibration": pid, "model": CALIBRATED.model_dump()}
    assert api.get("/api/calibration", headers=AUTH).json()["calibration"] == pid
    audit = api.get("/api/audit", headers=AUTH).json()
    assert any(e["action"] == "calibration" and e["outcome"] == "applied" and e["request"]["profile_id"] == pid
               for e in audit)  # fmt: skip
    # the gate and the analysis now judge on it
    a = api.post("/api/analysis", headers=AUTH, json={"mode": "pi-mbpi"}).json()
    assert a["model"]["B"] == pytest.approx(165.0) and a["model"]["J"] == pytest.approx(0.009)


def test_the_model_is_not_changed_under_a_law_that_runs_on_it(api: TestClient, data_dir: Path, restore) -> None:
    pid = profile(data_dir)
    h = lease_headers(api)
    assert api.put("/api/controller/mode", headers=h, json={"mode": "pi-mbpi"}).status_code == 200
    r = api.put("/api/calibration", headers=h, json={"profile_id": pid})
    assert r.status_code == 409 and "runs on the model" in r.json()["detail"]
    assert api.get("/api/calibration", headers=AUTH).json()["calibration"] is None


def test_a_model_the_controllers_are_unstable_on_is_refused_unless_forced(api, data_dir, restore) -> None:
    pid = profile(data_dir, JointParams(T_C=2.0))  # the retuned PI-MBPI is unstable with a 2 s PCU lag
    h = lease_headers(api)
    r = api.put("/api/calibration", headers=h, json={"profile_id": pid})
    detail = r.json()["detail"]
    assert r.status_code == 409 and detail["analysis"]["stable"] is False
    # the gate names the controller it judged unstable (the active one is off: the cascade)
    assert detail["controller"] == "pi-mbpi" and "pi-mbpi unstable" in detail["message"]
    assert api.get("/api/calibration", headers=AUTH).json()["calibration"] is None
    r = api.put("/api/calibration", headers=h, json={"profile_id": pid, "force": True})
    assert r.status_code == 200 and r.json()["calibration"] == pid


@pytest.mark.parametrize(
    ("body", "named"),
    [
        ({"profile_id": "nope"}, "no profile 'nope'"),
        ({"profile_id": "../etc"}, "profile_id"),
        ({"profile_id": 7}, "profile_id"),
        ({"profile_id": "x", "extra": 1}, "extra"),
        ({}, "profile_id"),
    ],
)
def test_bad_requests_are_422_naming_the_field(api: TestClient, body: dict, named: str) -> None:
    r = api.put("/api/calibration", headers=lease_headers(api), json=body)
    assert r.status_code == 422 and named in r.json()["detail"], r.text
    assert api.get("/api/calibration", headers=AUTH).json()["calibration"] is None


def test_a_profile_fit_is_served_as_its_model_against_its_runs(api: TestClient, data_dir: Path) -> None:
    """GET /api/calibrations/{id}/fit: each run's measured traces beside the model's, decimated,
    with that run's fit %; a run no longer readable is named in `missing`."""
    from app.experiments.plans import MultisinePlan, PcuStepsPlan
    from app.experiments.service import run_experiment
    from app.ident.calibrate import fit_and_save

    runs = [run_experiment(plan, "off", seed=i, data_dir=data_dir).run_id
            for i, plan in enumerate((PcuStepsPlan(), MultisinePlan(duration_s=8.0)))]  # fmt: skip
    _, saved = fit_and_save(data_dir, runs, [], JointParams(), "lab-3")
    r = api.get(f"/api/calibrations/{saved.id}/fit", headers=AUTH, params={"points": 300})
    assert r.status_code == 200, r.text
    fit = r.json()
    assert fit["profile_id"] == saved.id and fit["missing"] == []
    assert [(c["run_id"], c["role"]) for c in fit["runs"]] == [(runs[0], "fit"), (runs[1], "fit")]
    for c in fit["runs"]:
        n = len(c["t_s"])
        assert 150 <= n <= 300 and all(len(c[k]) == n for k in ("angle_rad", "angle_model_rad", "dp_kgcm2",
                                                                  "dp_model_kgcm2"))  # fmt: skip
        assert c["t_s"][0] == 0.0 and c["fit_pct"]["dp_kgcm2"] > 95.0
    assert fit["runs"][1]["plan_kind"] == "multisine" and fit["runs"][1]["fit_pct"]["angle_rad"] > 90.0
    # a profile whose run is gone: the rest is drawn, the gone one named
    pid = profile(data_dir)  # its runs "r1", "r2" were never recorded
    gone = api.get(f"/api/calibrations/{pid}/fit", headers=AUTH).json()
    assert gone["runs"] == [] and len(gone["missing"]) == 2 and "'r1'" in gone["missing"][0]
    assert api.get("/api/calibrations/nope/fit", headers=AUTH).status_code == 404
    for bad in ({"points": 10}, {"points": "many"}):
        r = api.get(f"/api/calibrations/{saved.id}/fit", headers=AUTH, params=bad)
        assert r.status_code == 422 and "points" in str(r.json()["detail"])
    assert api.get(f"/api/calibrations/{saved.id}/fit").status_code == 401
    # a run damaged on disk (a channel cut short, a time gone NaN): named, never a 500
    import h5py

    from app.experiments.catalog import Catalog

    paths = [Catalog(data_dir).get(r).path for r in runs]  # type: ignore[union-attr]
    with h5py.File(paths[0], "r+") as f:
        p1 = f["signals/p1_kgcm2"][:]
        del f["signals/p1_kgcm2"]
        f["signals/p1_kgcm2"] = p1[:-10]
    with h5py.File(paths[1], "r+") as f:
        f["signals/t_s"][5] = float("nan")
    damaged = api.get(f"/api/calibrations/{saved.id}/fit", headers=AUTH)
    assert damaged.status_code == 200 and damaged.json()["runs"] == []
    missing = damaged.json()["missing"]
    assert "p1_kgcm2 differ in length" in missing[0] and "t_s is not finite and increasing" in missing[1]


@pytest.mark.parametrize(("field", "value"), [("quick", "yes"), ("apply", 1), ("quick", "true")])
def test_a_sequence_takes_booleans_only_as_booleans(api: TestClient, field: str, value: object) -> None:
    """One strictness for booleans across the API (`force` at /api/lease refuses "yes" too)."""
    r = api.post("/api/calibration/sequence", headers=lease_headers(api), json={field: value})
    assert r.status_code == 422 and r.json()["detail"].startswith(field), r.text
    assert api.get("/api/calibration/sequence", headers=AUTH).json()["status"] == "idle"


def test_a_sequence_is_refused_while_tripped_naming_the_trip(api: TestClient) -> None:
    h = lease_headers(api)
    assert api.post("/api/estop", headers=h).status_code == 200
    r = api.post("/api/calibration/sequence", headers=h, json={"quick": True})
    assert r.status_code == 409, r.text
    assert r.json()["detail"].startswith("calibration: tripped (estop at ") and "softarm reset" in r.json()["detail"]
    assert api.get("/api/calibration/sequence", headers=AUTH).json()["status"] == "idle"  # nothing started
