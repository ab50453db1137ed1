"""Every route and its class of bad input: 4xx with a `detail` naming the field, never a 500,
always strict JSON (no NaN or Infinity in the answer), and nothing changed.

The classes: non-finite numbers (`1e400` parses as inf, `NaN`, `Infinity`), huge finite ones
(`1e300`: past every bound), wrong types (`true` where a number goes, text, arrays), unknown and
missing fields, bad query and path parameters, a body that is not JSON. The bodies are sent as
raw text, as a client could; the routes' classes stand for every field of the same kind.
"""

from __future__ import annotations

import json
from typing import Any

import pytest
from fastapi.testclient import TestClient

from tests.backend.conftest import AUTH, lease_headers

pytestmark = pytest.mark.system

RUN = "20261213T000000Z-abcdef"  # a well-formed run id that does not exist

# (case id, method, path, raw body or None, what the detail must name)
CASES: list[tuple[str, str, str, str | None, str]] = [
    ("gains non-finite", "put", "/api/controller/gains", '{"mode": "pid", "gains": {"Kp": 1e400}}', "gains.Kp"),
    ("gains NaN", "put", "/api/controller/gains", '{"mode": "pid", "gains": {"Ki": NaN}}', "gains.Ki"),
    ("gains Infinity", "put", "/api/controller/gains", '{"mode": "pid", "gains": {"Kd": -Infinity}}', "gains.Kd"),
    ("gains huge", "put", "/api/controller/gains", '{"mode": "pid", "gains": {"Kp": 1e300}}', "gains.Kp"),
    ("cascade gain huge", "put", "/api/controller/gains", '{"mode": "pi-mbpi", "gains": {"Ki_tau": 1e300}}',
     "gains.Ki_tau"),
    ("gains bool", "put", "/api/controller/gains", '{"mode": "pid", "gains": {"Kp": true}}', "gains.Kp"),
    ("gains text", "put", "/api/controller/gains", '{"mode": "pid", "gains": {"Kp": "0.5"}}', "Kp"),
    ("gains nested", "put", "/api/controller/gains", '{"mode": "pid", "gains": {"Kp": [0.5]}}', "gains.Kp"),
    ("gains unknown key", "put", "/api/controller/gains", '{"mode": "pid", "gains": {"Kq": 1}}', "Kq"),
    ("gains ratio fraction", "put", "/api/controller/gains", '{"mode": "pi-mbpi", "gains": {"ratio": 2.5}}', "ratio"),
    ("gains force text", "put", "/api/controller/gains", '{"mode": "pid", "gains": {}, "force": "yes"}', "force"),
    ("gains unknown field", "put", "/api/controller/gains", '{"mode": "pid", "gains": {}, "when": 1}', "when"),
    ("gains missing", "put", "/api/controller/gains", '{"mode": "pid"}', "gains"),
    ("mode unknown", "put", "/api/controller/mode", '{"mode": "lqr"}', "mode"),
    ("mode number", "put", "/api/controller/mode", '{"mode": 1e400}', "mode"),
    ("setpoint non-finite", "put", "/api/setpoint", '{"angle_rad": 1e400}', "angle_rad"),
    ("setpoint huge", "put", "/api/setpoint", '{"angle_rad": -1e300}', "angle_rad"),
    ("setpoint bool", "put", "/api/setpoint", '{"angle_rad": true}', "angle_rad"),
    ("torque NaN", "put", "/api/setpoint", '{"torque_nm": NaN}', "torque_nm"),
    ("torque huge", "put", "/api/setpoint", '{"torque_nm": 1e300}', "torque_nm"),
    ("setpoint missing", "put", "/api/setpoint", "{}", "angle_rad"),
    ("setpoint not JSON", "put", "/api/setpoint", "angle_rad=0.1", "body"),
    ("setpoint array", "put", "/api/setpoint", "[0.1]", "body"),
    ("plant non-finite", "put", "/api/plant", '{"load_kg": -1e400}', "load_kg"),
    ("plant huge", "put", "/api/plant", '{"T_C": 1e300}', "T_C"),
    ("plant bool", "put", "/api/plant", '{"hysteresis": true}', "hysteresis"),
    ("plant unknown", "put", "/api/plant", '{"J": 0.01}', "J"),
    ("analysis plant non-finite", "post", "/api/analysis", '{"mode": "pid", "plant": {"J": 1e400}}', "plant.J"),
    ("analysis plant huge", "post", "/api/analysis", '{"mode": "pi-mbpi", "plant": {"A": -1e300}}', "plant.A"),
    ("analysis plant tiny", "post", "/api/analysis", '{"mode": "pid", "plant": {"T_C": 1e-300}}', "plant.T_C"),
    ("analysis plant bool", "post", "/api/analysis", '{"mode": "pid", "plant": {"B": false}}', "plant.B"),
    ("analysis plant unknown", "post", "/api/analysis", '{"mode": "pid", "plant": {"X": 1}}', "plant.X"),
    ("analysis gain huge", "post", "/api/analysis", '{"mode": "pi-pi", "gains": {"Kp_pos": 1e300}}', "gains.Kp_pos"),
    ("analysis gain non-finite", "post", "/api/analysis", '{"mode": "pid", "gains": {"Kd": 1e400}}', "gains.Kd"),
    ("analysis no verdict", "post", "/api/analysis", '{"mode": "p-only", "gains": {"Kp": 0}}', "gains.Kp"),
    ("experiment plan non-finite", "post", "/api/experiments",
     '{"plan": {"kind": "sine", "omega_rad_s": 1e400}, "controller": "pid"}', "plan.omega_rad_s"),
    ("experiment plan huge", "post", "/api/experiments",
     '{"plan": {"kind": "torque-step", "steps": [[0.2, 1e300]]}, "controller": "torque"}', "plan.steps"),
    ("experiment plan bool", "post", "/api/experiments",
     '{"plan": {"kind": "sine", "duration_s": true}, "controller": "pid"}', "plan.duration_s"),
    ("experiment plan kind", "post", "/api/experiments", '{"plan": {"kind": "warp"}, "controller": "pid"}', "plan"),
    ("experiment plan unknown", "post", "/api/experiments",
     '{"plan": {"kind": "step", "omega_rad_s": 2}, "controller": "pid"}', "plan.omega_rad_s"),
    ("experiment gain huge", "post", "/api/experiments",
     '{"plan": {"kind": "sine"}, "controller": "pid", "gains": {"Kp": 1e300}}', "gains.Kp"),
    ("experiment gain non-finite", "post", "/api/experiments",
     '{"plan": {"kind": "sine"}, "controller": "pid", "gains": {"Kp": 1e400}}', "gains.Kp"),
    ("experiment missing", "post", "/api/experiments", '{"plan": {"kind": "sine"}}', "controller"),
    ("sweep gains non-finite", "post", "/api/sweeps",
     '{"controller": "pid", "grid": ["Kp=0:1:3"], "gains": {"Ki": 1e400}}', "gains.Ki"),
    ("sweep gains huge", "post", "/api/sweeps",
     '{"controller": "pid", "grid": ["Kp=0:1:3"], "gains": {"Ki": 1e300}}', "Ki"),
    ("sweep grid non-finite", "post", "/api/sweeps", '{"controller": "pid", "grid": ["Kp=0:1e400:3"]}', "grid"),
    ("sweep grid huge", "post", "/api/sweeps", '{"controller": "pid", "grid": ["J=0.01:1e300:3"]}', "J"),
    ("sweep seed huge", "post", "/api/sweeps", '{"controller": "pid", "grid": ["Kp=0:1:3"], "seed": 1e300}', "seed"),
    ("sweep random bool", "post", "/api/sweeps", '{"controller": "pid", "grid": ["Kp=0:1:3"], "random": true}',
     "random"),
    ("sweep plan non-finite", "post", "/api/sweeps",
     '{"controller": "pid", "grid": ["Kp=0:1:3"], "plan": {"kind": "sine", "duration_s": 1e400}}', "plan.duration_s"),
    ("sweep plan critical-gain", "post", "/api/sweeps",
     '{"controller": "p-only", "grid": ["Kp=0:1:3"], "plan": {"kind": "critical-gain"}}', "plan.kind"),
    ("sweep executor port", "post", "/api/sweeps",
     '{"controller": "pid", "grid": ["Kp=0:1:3"], "executor": "dask://h:99999"}', "executor"),
    ("sweep executor nobody answers", "post", "/api/sweeps",
     '{"controller": "pid", "grid": ["Kp=0:1:3"], "executor": "dask://127.0.0.1:1"}',
     "executor: no Dask scheduler answers at dask://127.0.0.1:1"),
    ("sweep too many points", "post", "/api/sweeps",
     '{"controller": "pid", "grid": ["Kp=0:1:1000", "Ki=0:1:1000"]}', "100000"),
    ("lease holder bool", "post", "/api/lease", '{"holder": true}', "holder"),
    ("lease force number", "post", "/api/lease", '{"holder": "x", "force": 1}', "force"),
    ("audit limit non-finite", "get", "/api/audit?limit=1e400", None, "limit"),
    ("audit limit huge", "get", "/api/audit?limit=100000000000000000000000", None, "limit"),
    ("runs limit text", "get", "/api/runs?limit=abc", None, "limit"),
    ("signals max NaN", "get", f"/api/runs/{RUN}/signals?max_samples=NaN", None, "max_samples"),
    ("run id path", "get", "/api/runs/..%20etc", None, "run_id"),
    ("abort run id path", "post", "/api/experiments/not%20a%20run/abort", None, "run_id"),
    ("sweep id path", "get", "/api/sweeps/%2E%2E", None, "sweep_id"),
    ("replay speed huge", "put", "/api/viewer/replay", f'{{"run_id": "{RUN}", "speed": 1e300}}', "speed"),
    ("replay time non-finite", "put", "/api/viewer/replay", f'{{"run_id": "{RUN}", "t_s": 1e400}}', "t_s"),
    ("replay run id", "put", "/api/viewer/replay", '{"run_id": "../etc"}', "run_id"),
    ("replay no such run", "put", "/api/viewer/replay", '{"run_id": "no-such-run"}', "run_id"),
    ("campaign unknown plan", "post", "/api/queue",
     '{"name": "c", "items": [{"plan": {"kind": "stepp"}, "controller": "pid"}]}', "items.0.plan"),
    ("campaign unknown key", "post", "/api/queue",
     '{"name": "c", "items": [{"plan": {"kind": "step"}, "controller": "pid", "colour": 1}]}', "items.0.colour"),
    ("campaign repeat negative", "post", "/api/queue",
     '{"name": "c", "items": [{"plan": {"kind": "step"}, "controller": "pid", "repeat": -1}]}', "items.0.repeat"),
    ("campaign repeat bool", "post", "/api/queue",
     '{"name": "c", "items": [{"plan": {"kind": "step"}, "controller": "pid", "repeat": true}]}', "items.0.repeat"),
    ("campaign settle non-finite", "post", "/api/queue",
     '{"name": "c", "items": [{"plan": {"kind": "step"}, "controller": "pid", "settle_s": 1e400}]}', "settle_s"),
    ("campaign off runs no step", "post", "/api/queue",
     '{"name": "c", "items": [{"plan": {"kind": "step"}, "controller": "off"}]}', "controller"),
    ("campaign unstable gains", "post", "/api/queue",
     '{"name": "c", "items": [{"plan": {"kind": "step"}, "controller": "pi-mbpi"},'
     ' {"plan": {"kind": "step"}, "controller": "pid", "gains": {"Kp": 100, "Ki": 1000}}]}', "items.1.gains"),
    ("campaign name path", "post", "/api/queue", '{"name": "../x", "items": []}', "name"),
    ("campaign rest beyond the rig", "post", "/api/queue",
     '{"name": "c", "items": [{"plan": {"kind": "step"}, "controller": "pid", "rest_rad": 3.0}]}', "items.0.rest_rad"),
    ("campaign step beyond the rig", "post", "/api/queue",
     '{"name": "c", "items": [{"plan": {"kind": "step", "steps": [[0.5, 3.0]]}, "controller": "pid"}]}', "items.0"),
    ("lease as the queue", "post", "/api/lease", '{"holder": "queue"}', "holder"),
    ("queue entry path", "delete", "/api/queue/entries/0", None, "entry_id"),
    ("queue entry none", "delete", "/api/queue/entries/99999", None, "entry_id"),
    ("queue move index", "put", "/api/queue/entries/1", '{"index": -1}', "index"),
    ("queue history limit", "get", "/api/queue/history?limit=1e400", None, "limit"),
    ("campaign id path", "get", "/api/queue/campaigns/..%20x", None, "campaign_id"),
]  # fmt: skip


def _no_nan(constant: str) -> float:
    raise AssertionError(f"the answer carries {constant}: not JSON")


def _snapshot(api: TestClient) -> dict[str, Any]:
    """What a bad request must not change: the controllers and their gains, the state, the current run."""
    state = api.get("/api/state", headers=AUTH).json()
    controller = api.get("/api/controller", headers=AUTH).json()
    return {
        "mode": controller["mode"],
        "gains": controller["all_gains"],
        "state": {k: state[k] for k in ("reference_rad", "load_kg", "plan_active", "trip", "law")},
        "run": api.get("/api/experiments/current", headers=AUTH).json()["run_id"],
        "sweeps": [s["sweep_id"] for s in api.get("/api/sweeps", headers=AUTH).json()],
        "queue": api.get("/api/queue", headers=AUTH).json()["queued"],
        "replay": api.get("/api/viewer/replay", headers=AUTH).json()["active"],
    }


@pytest.mark.parametrize(("case", "method", "path", "body", "field"), CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_4xx_naming_the_field_and_changes_nothing(
    api: TestClient, case: str, method: str, path: str, body: str | None, field: str
) -> None:
    h = {**lease_headers(api), "Content-Type": "application/json"}
    api.put("/api/controller/mode", headers=h, json={"mode": "pid"})  # a controller on: the loop is live
    before = _snapshot(api)
    seen = {e["id"] for e in api.get("/api/audit", headers=AUTH).json()}
    r = api.request(method, path, headers=h, content=body)
    assert 400 <= r.status_code < 500, (r.status_code, r.text)
    answer = json.loads(r.text, parse_constant=_no_nan)
    detail = answer["detail"]
    assert field in (detail if isinstance(detail, str) else json.dumps(detail)), detail
    assert "\n" not in json.dumps(detail)
    assert _snapshot(api) == before
    new = [e for e in api.get("/api/audit", headers=AUTH).json() if e["id"] not in seen]
    assert all(e["outcome"] in ("invalid", "refused") for e in new), new


@pytest.mark.parametrize("content_type", ["application/x-www-form-urlencoded", None, "text/plain"])
def test_a_body_sent_as_a_form_says_to_send_json(api: TestClient, content_type: str | None) -> None:
    """`curl -d '{…}'` without `-H Content-Type: application/json` sends a form: the answer says so,
    rather than a field error about a body that was never read as JSON; nothing changes."""
    h = {**lease_headers(api)} | ({"Content-Type": content_type} if content_type else {})
    before = _snapshot(api)
    r = api.put("/api/setpoint", headers=h, content='{"angle_rad": 0.1}')
    assert r.status_code == 422
    assert r.json()["detail"] == ("body: send JSON with Content-Type: application/json (got "
                                  f"{content_type or 'no Content-Type'})")  # fmt: skip
    assert _snapshot(api) == before
