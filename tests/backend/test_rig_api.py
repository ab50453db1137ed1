"""The API over a live rig of two joints: `?joint=NAME` addresses a joint on every joint-addressed
route and on the telemetry; the first joint is the default; a joint the rig lacks is a 422 (a 4422
close on the WebSocket) naming the rig's joints, and changes nothing."""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from app.channels import CH, CHANNELS
from app.ident.profiles import new_profile, save_profile
from app.rigs.store import load_rig
from app.rt import shm
from app.settings import Settings
from backend.main import create_app
from backend.telemetry import decode_binary
from drivers.params import JointParams
from tests.backend.conftest import AUTH, TOKEN, lease_headers
from tests.system.procs import start_control, stop

PAIR = load_rig("testbed-pair", None)
UNKNOWN = "joint: no joint 'third' here; the rig's joints: first, second"


@pytest.fixture(scope="module")
def pair_segment() -> Iterator[str]:
    name = f"softarm-api-{uuid.uuid4().hex[:8]}"
    proc = start_control(name, "--rig", "testbed-pair")
    yield name
    stop(proc)
    shm.segment_path(name).unlink(missing_ok=True)


@pytest.fixture
def api(pair_segment: str, tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(segment=pair_segment, token=TOKEN, data_dir=tmp_path / "data", lease_s=30.0)
    with TestClient(create_app(settings)) as client:
        yield client
        h = lease_headers(client, "cleanup")
        cur = client.get("/api/experiments/current", headers=AUTH).json()
        if cur["active"]:
            client.post(f"/api/experiments/{cur['run_id']}/abort", headers=h)
        client.post("/api/reset", headers=h)


def test_the_rig_and_each_joints_state(api: TestClient) -> None:
    rig = api.get("/api/rig", headers=AUTH).json()
    assert rig["name"] == "testbed-pair" and [j["name"] for j in rig["joints"]] == ["first", "second"]
    assert rig["joints"][1]["angle_limit_rad"] == pytest.approx(PAIR.joints[1].plant.angle_limit_rad - 0.05)
    assert rig["description"]["joints"][1]["plant"]["J"] == 0.02
    first = api.get("/api/state", headers=AUTH).json()
    second = api.get("/api/state?joint=second", headers=AUTH).json()
    assert first["joint"] == "first" and second["joint"] == "second"
    assert first["inertia_kgm2"] == pytest.approx(PAIR.joints[0].plant.J) and second["inertia_kgm2"] == 0.02
    assert [j["name"] for j in second["joints"]] == ["first", "second"]
    for path in ("/api/state?joint=third", "/api/controller?joint=third"):
        r = api.get(path, headers=AUTH)
        assert r.status_code == 422 and r.json()["detail"] == UNKNOWN, r.text


def test_a_joints_controller_gains_and_set_point_are_its_own(api: TestClient) -> None:
    """A switch, a retune (through the gate, on the joint's model) and a set-point on the second joint
    leave the first's as they were; a request to a joint the rig lacks changes nothing."""
    h = lease_headers(api)
    before = api.get("/api/controller", headers=AUTH).json()
    r = api.put("/api/controller/mode?joint=third", headers=h, json={"mode": "pid"})
    assert r.status_code == 422 and r.json()["detail"] == UNKNOWN
    assert api.put("/api/controller/mode?joint=second", headers=h, json={"mode": "pid"}).status_code == 200
    unstable = api.put("/api/controller/gains?joint=second", headers=h, json={"mode": "pid", "gains": {"Kp": -5.0}})
    assert unstable.status_code in (409, 422), unstable.text
    r = api.put("/api/controller/gains?joint=second", headers=h, json={"mode": "pid", "gains": {"Kp": 3.0}})
    assert r.status_code == 200, r.text
    second = api.get("/api/controller?joint=second", headers=AUTH).json()
    assert second["mode"] == "pid" and second["gains"]["Kp"] == 3.0
    first = api.get("/api/controller", headers=AUTH).json()
    assert first["mode"] == before["mode"] and first["all_gains"]["pid"] == before["all_gains"]["pid"]
    limit = PAIR.joints[1].plant.angle_limit_rad - 0.05  # beyond the first joint's own limit
    assert api.put("/api/setpoint?joint=second", headers=h, json={"angle_rad": limit - 0.01}).status_code == 200
    state = api.get("/api/state?joint=second", headers=AUTH).json()
    assert (
        state["joints"][1]["reference_rad"] == pytest.approx(limit - 0.01)
        and state["joints"][0]["reference_rad"] == 0.0
    )
    r = api.put("/api/setpoint?joint=second", headers=h, json={"angle_rad": limit + 0.01})
    assert r.status_code == 422 and r.json()["detail"].startswith("angle_rad: must lie within ±")


def test_an_experiment_on_the_second_joint(api: TestClient) -> None:
    """POST /api/experiments?joint=second: the plan runs on that joint (its reference moves, the
    first's does not) and the current experiment names it."""
    h = lease_headers(api)
    body = {"plan": {"kind": "sine", "duration_s": 1.0}, "controller": "pi-mbpi"}
    r = api.post("/api/experiments?joint=third", headers=h, json=body)
    assert r.status_code == 422 and r.json()["detail"] == UNKNOWN
    r = api.post("/api/experiments?joint=second", headers=h, json=body)
    assert r.status_code == 202, r.text
    assert r.json()["joint"] == "second"
    moved = set()
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        cur = api.get("/api/experiments/current", headers=AUTH).json()
        joints = api.get("/api/state", headers=AUTH).json()["joints"]
        moved |= {j["name"] for j in joints if abs(j["reference_rad"]) > 1e-3}
        if not cur["active"]:
            break
        time.sleep(0.05)
    assert cur["status"] == "completed" and cur["joint"] == "second" and moved == {"second"}


def test_the_telemetry_of_one_joint(api: TestClient) -> None:
    """?joint=second: its channels by their own names, its samples (its inertia); no joint: every
    column, each under its joint; a joint the rig lacks: closed with 4422 naming it."""
    with api.websocket_connect(f"/ws/telemetry?token={TOKEN}&rate_hz=20&joint=second") as ws:
        hello = ws.receive_json()
        assert hello["channels"] == list(CHANNELS) and hello["joints"] == ["first", "second"]
        frame = decode_binary(ws.receive_bytes())
        assert frame["data"].shape[0] == len(CHANNELS)
        assert frame["data"][CH["inertia_kgm2"], -1] == pytest.approx(0.02)
    with api.websocket_connect(f"/ws/telemetry?token={TOKEN}&rate_hz=20") as ws:
        hello = ws.receive_json()
        assert hello["channels"][:2] == ["first.t_s", "first.reference_rad"] and len(hello["channels"]) == 2 * len(CH)
    with (
        pytest.raises(WebSocketDisconnect) as exc,
        api.websocket_connect(f"/ws/telemetry?token={TOKEN}&joint=third") as ws,
    ):
        ws.receive_json()
    assert exc.value.code == 4422 and exc.value.reason == UNKNOWN


def _profile(data: Path, model: JointParams) -> str:
    params = {k: {"value": v, "stderr": 0.0, "ci95": [v, v]} for k, v in {"J": model.J}.items()}
    identified = {"params": params, "runs": ["20250101T000000Z-00000001"], "fit_pct": {"angle_rad": 95.0}}
    profile = new_profile(identified, model, "pair")
    save_profile(data, profile)
    return profile.id


def test_a_profile_goes_in_force_on_its_joint_only(api: TestClient, tmp_path: Path) -> None:
    """PUT /api/calibration?joint=second: the second joint's model, the first's untouched; a profile of
    another joint's geometry is refused (its limits would be wrong); null puts the rig's model back."""
    h = lease_headers(api)
    data = tmp_path / "data"
    second = PAIR.joints[1].controller_model()
    own = _profile(data, second.model_copy(update={"J": 0.021}))
    paper = _profile(data, JointParams(J=0.021))  # the first joint's geometry
    r = api.put("/api/calibration?joint=second", headers=h, json={"profile_id": own})
    assert r.status_code == 200, r.text
    assert r.json()["calibration"] == own and r.json()["model"]["J"] == 0.021
    assert api.get("/api/calibration", headers=AUTH).json()["calibration"] is None
    r = api.put("/api/calibration?joint=second", headers=h, json={"profile_id": paper})
    assert r.status_code == 422, r.text
    assert api.get("/api/calibration?joint=second", headers=AUTH).json()["calibration"] == own
    r = api.put("/api/calibration?joint=second", headers=h, json={"profile_id": None})
    assert r.status_code == 200 and r.json()["model"] == second.model_dump()


def test_a_sweep_runs_on_a_rigs_joint_and_refuses_one_it_lacks(api: TestClient) -> None:
    body = {"controller": "pid", "plan": {"kind": "step", "duration_s": 1.0, "steps": [[0.2, 0.3]]},
            "grid": ["Kp=0.4"], "rig": "testbed-pair"}  # fmt: skip
    r = api.post("/api/sweeps", headers=AUTH, json={**body, "joint": "third"})
    assert (
        r.status_code == 422
        and r.json()["detail"] == "joint: testbed-pair has no joint 'third'; its joints: first, second"
    )
    r = api.post("/api/sweeps", headers=AUTH, json={**body, "rig": "nope"})
    assert r.status_code == 422 and r.json()["detail"].startswith("rig: no rig 'nope'"), r.text
    r = api.post("/api/sweeps", headers=AUTH, json={**body, "joint": "second"})
    assert r.status_code == 202, r.text
    sweep = r.json()["sweep_id"]
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        st = api.get(f"/api/sweeps/{sweep}", headers=AUTH).json()
        if st["status"] != "running":
            break
        time.sleep(0.2)
    assert st["status"] == "completed", st


def test_a_campaign_item_names_its_joint_and_is_checked_against_it(api: TestClient) -> None:
    item = {"plan": {"kind": "step", "duration_s": 1.0, "steps": [[0.2, 0.3]]}, "controller": "pi-mbpi"}
    r = api.post("/api/queue/check", headers=AUTH, json={"name": "c", "items": [{**item, "joint": "third"}]})
    assert r.status_code == 422 and r.json()["detail"] == f"items.0.{UNKNOWN}", r.text
    second_limit = PAIR.joints[1].plant.angle_limit_rad - 0.05
    far = {**item, "joint": "second", "rest_rad": second_limit + 0.01}
    r = api.post("/api/queue/check", headers=AUTH, json={"name": "c", "items": [far]})
    assert (
        r.status_code == 422 and r.json()["detail"] == f"items.0.rest_rad: within ±{second_limit:.3f} rad on this rig"
    )
    ok = {**item, "joint": "second", "rest_rad": second_limit - 0.01}  # beyond the first joint's limit, within its own
    assert api.post("/api/queue/check", headers=AUTH, json={"name": "c", "items": [ok]}).status_code == 200
