"""Every REST route and its errors, in-process over a live control process."""

from __future__ import annotations

import os
import time
from pathlib import Path

import h5py
import pytest
from fastapi.testclient import TestClient

import backend.gate
from app.experiments.plans import StepPlan
from app.experiments.service import run_experiment
from app.rt.locks import open_locked
from app.settings import Settings
from backend.main import create_app
from backend.queue import QUEUE_LOCK
from tests.backend.conftest import AUTH, TOKEN, lease_headers
from tests.system.procs import wait_for

pytestmark = pytest.mark.system

WRITES = [
    ("put", "/api/controller/mode", {"mode": "pid-zn"}),
    ("put", "/api/controller/gains", {"mode": "pid-zn", "gains": {"Kp": 0.5}}),
    ("put", "/api/setpoint", {"angle_rad": 0.1}),
    ("post", "/api/experiments", {"plan": {"kind": "sine"}, "controller": "pi-mbpi"}),
    ("post", "/api/reset", None),
    ("put", "/api/plant", {"load_kg": 0.0}),
]


def test_every_route_needs_the_token(api: TestClient) -> None:
    for route in api.app.routes:
        path = getattr(route, "path", "")
        if not path.startswith("/api"):
            continue
        for method in getattr(route, "methods", ()) - {"HEAD"}:
            concrete = path.replace("{run_id}", "20261213T000000Z-abcdef")
            r = api.request(method, concrete)
            assert r.status_code == 401, (method, path, r.status_code)


def test_the_schema_and_its_pages_need_the_token_too(api: TestClient) -> None:
    for path in ("/openapi.json", "/docs", "/redoc"):
        assert api.get(path).status_code in (401, 404), path  # /redoc is not served at all
    assert api.get("/openapi.json", headers=AUTH).json()["info"]["title"] == "softarm"
    page = api.get(f"/docs?token={TOKEN}")  # a browser: once by query, then the cookie
    assert page.status_code == 200 and "/openapi.json" in page.text
    assert api.get("/openapi.json").status_code == 200  # the page's own fetch carries the cookie


def test_token_by_query_once_then_cookie(api: TestClient) -> None:
    assert api.get(f"/api/health?token={TOKEN}").status_code == 200
    assert "softarm_token" in api.cookies
    assert api.get("/api/health").status_code == 200  # the cookie carries it
    api.cookies.clear()
    assert api.get("/api/health?token=wrong").status_code == 401


@pytest.mark.parametrize("scheme", ["http", "https"])
def test_every_token_cookie_is_the_one_cookie(segment: str, tmp_path: Path, scheme: str) -> None:
    """A valid ?token= on a route, /docs or the panel's / sets the same cookie: HttpOnly, SameSite
    strict, and Secure over https (one set_token_cookie; the viewer proxy's is it too)."""
    settings = Settings(segment=segment, token=TOKEN, data_dir=tmp_path / "data")
    with TestClient(create_app(settings), base_url=f"{scheme}://testserver") as client:
        for path in ("/api/health", "/docs", "/"):
            r = client.get(f"{path}?token={TOKEN}", follow_redirects=False)
            assert r.status_code in (200, 303), (path, r.status_code)
            cookie = r.headers["set-cookie"].lower()
            assert cookie.startswith(f"softarm_token={TOKEN.lower()};") and "httponly" in cookie, (path, cookie)
            assert "samesite=strict" in cookie and ("secure" in cookie) is (scheme == "https"), (path, cookie)
            client.cookies.clear()
        r = client.get("/api/health", headers={"Authorization": "Bearer wrong"})
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"


@pytest.mark.parametrize(("method", "path", "body"), WRITES)
def test_writes_need_the_lease(api: TestClient, method: str, path: str, body: dict | None) -> None:
    r = api.request(method, path, headers=AUTH, json=body)
    assert r.status_code == 403 and "X-Lease" in r.json()["detail"]
    r = api.request(method, path, headers={**AUTH, "X-Lease": "forged"}, json=body)
    assert r.status_code == 403


def test_health_and_state(api: TestClient) -> None:
    h = api.get("/api/health", headers=AUTH).json()
    assert h["status"] == "ok" and h["control_alive"] and h["heartbeat_age_s"] < 0.5
    assert h["driver"] == "sim" and h["timing"]["ticks"] > 0 and "lateness_p99_us" in h["timing"]
    st = api.get("/api/state", headers=AUTH).json()
    for key in ("t_s", "mode", "angle_rad", "velocity_rad_s", "reference_rad", "dp_cmd_kgcm2", "p1_kgcm2",
                "p2_kgcm2", "torque_est_nm", "torque_meas_nm", "inertia_kgm2", "trip"):  # fmt: skip
        assert key in st
    assert st["trip"] is None


def test_the_lease_is_exclusive_expires_and_can_be_forced(segment: str, tmp_path: Path) -> None:
    settings = Settings(segment=segment, token=TOKEN, data_dir=tmp_path, lease_s=0.5)
    with TestClient(create_app(settings)) as api:
        a = api.post("/api/lease", headers=AUTH, json={"holder": "alice"}).json()
        r = api.post("/api/lease", headers=AUTH, json={"holder": "bob"})
        assert r.status_code == 409 and "alice" in r.json()["detail"]
        renewed = api.post("/api/lease", headers={**AUTH, "X-Lease": a["lease_id"]}, json={"holder": "alice"}).json()
        assert renewed["lease_id"] == a["lease_id"]
        b = api.post("/api/lease", headers=AUTH, json={"holder": "bob", "force": True}).json()
        assert b["holder"] == "bob" and b["lease_id"] != a["lease_id"]
        old = {**AUTH, "X-Lease": a["lease_id"]}
        assert api.put("/api/setpoint", headers=old, json={"angle_rad": 0.0}).status_code == 403
        audit = api.get("/api/audit", headers=AUTH).json()
        assert any(e["action"] == "lease.takeover" and e["request"]["from"] == "alice" for e in audit)
        time.sleep(0.6)  # expires without renewal
        assert api.get("/api/lease", headers=AUTH).json() == {"held": False, "holder": None, "expires_s": None}
        c = api.post("/api/lease", headers=AUTH, json={"holder": "carol"})
        assert c.status_code == 200
        assert api.delete("/api/lease", headers={**AUTH, "X-Lease": c.json()["lease_id"]}).status_code == 200
        assert api.get("/api/lease", headers=AUTH).json()["held"] is False


def test_controller_mode_gains_and_the_stability_gate(api: TestClient) -> None:
    h = lease_headers(api)
    c = api.get("/api/controller", headers=AUTH).json()
    assert {p["name"] for p in c["presets"]} >= {"pid-zn", "pid-chr", "pi-pi", "pi-mbpi", "torque", "off"}
    assert c["all_gains"]["pid-chr"]["Kp"] == 0.2
    r = api.put("/api/controller/mode", headers=h, json={"mode": "pi-mbpi"})
    assert r.status_code == 200 and r.json()["mode"] == "pi-mbpi"
    assert api.get("/api/controller", headers=AUTH).json()["mode"] == "pi-mbpi"
    unstable = {"mode": "pi-mbpi", "gains": {"Kp_pos": 100.0, "Kp_tau": 0.01, "Kd_pos": 0.0}}
    r = api.put("/api/controller/gains", headers=h, json=unstable)
    assert r.status_code == 409
    body = r.json()["detail"]
    assert body["analysis"]["stable"] is False and body["analysis"]["hurwitz_minors"] and body["analysis"]["poles"]
    assert api.get("/api/controller", headers=AUTH).json()["gains"]["Kp_pos"] == 12.0  # nothing changed
    r = api.put("/api/controller/gains", headers=h, json={**unstable, "force": True})
    assert r.status_code == 200 and r.json()["analysis"]["stable"] is False
    r = api.put("/api/controller/gains", headers=h, json={"mode": "pi-mbpi", "gains": {"Kp_pos": 12.0, "Kp_tau": 3.0,
                                                                                      "Kd_pos": 0.9}})  # fmt: skip
    assert r.status_code == 200 and r.json()["analysis"]["stable"] is True
    assert r.json()["applied_t_s"] > 0
    assert api.get("/api/controller", headers=AUTH).json()["gains"]["Kp_tau"] == 3.0


def _audit_last(api: TestClient, action: str) -> dict:
    return next(e for e in api.get("/api/audit", headers=AUTH).json() if e["action"] == action)


def test_gains_in_an_experiment_pass_the_same_stability_gate(api: TestClient) -> None:
    h = lease_headers(api)
    before = api.get("/api/experiments/current", headers=AUTH).json()["run_id"]
    unstable = {"plan": {"kind": "sine", "duration_s": 2}, "controller": "pid", "gains": {"Kp": 100, "Ki": 1000}}
    r = api.post("/api/experiments", headers=h, json=unstable)
    assert r.status_code == 409, r.text
    detail = r.json()["detail"]
    assert "unstable" in detail["message"] and detail["analysis"]["stable"] is False and detail["analysis"]["poles"]
    assert api.get("/api/experiments/current", headers=AUTH).json()["run_id"] == before  # nothing started
    assert not api.get("/api/state", headers=AUTH).json()["plan_active"]
    assert _audit_last(api, "experiment")["outcome"] == "refused"
    assert api.get("/api/controller", headers=AUTH).json()["all_gains"]["pid"]["Kp"] == 0.4
    r = api.post("/api/experiments", headers=h, json={**unstable, "force": True})
    assert r.status_code == 202 and r.json()["active"], r.text
    assert _audit_last(api, "experiment")["outcome"] == "applied"
    api.post(f"/api/experiments/{r.json()['run_id']}/abort", headers=h)


def test_the_gate_judges_the_gains_the_loop_will_run(api: TestClient) -> None:
    """The loop applies overrides on top of the controller's current gains: those are judged."""
    h = lease_headers(api)
    forced = {"mode": "pid", "gains": {"Kp": 100, "Ki": 1000}, "force": True}
    assert api.put("/api/controller/gains", headers=h, json=forced).status_code == 200
    # Kd alone is stable with the preset's Kp and Ki, not with the Kp and Ki the loop holds now.
    r = api.put("/api/controller/gains", headers=h, json={"mode": "pid", "gains": {"Kd": 0.08}})
    assert r.status_code == 409 and r.json()["detail"]["analysis"]["stable"] is False
    sine = {"plan": {"kind": "sine", "duration_s": 2}, "controller": "pid", "gains": {"Kd": 0.08}}
    assert api.post("/api/experiments", headers=h, json=sine).status_code == 409
    back = {"mode": "pid", "gains": {"Kp": 0.4, "Ki": 7.0, "Kd": 0.08}}
    r = api.put("/api/controller/gains", headers=h, json=back)
    assert r.status_code == 200 and r.json()["analysis"]["stable"] is True


def test_torque_gains_pass_the_stability_gate(api: TestClient) -> None:
    """The torque loop is judged like the others: an observer faster than the tick can integrate
    (Tv 0.1 ms at 2 kHz) makes the model torque it feeds back diverge."""
    h = lease_headers(api)
    r = api.put("/api/controller/gains", headers=h, json={"mode": "torque", "gains": {"Tv": 0.0001}})
    assert r.status_code == 409, r.text
    analysis = r.json()["detail"]["analysis"]
    assert analysis["stable"] is False and analysis["sampled"]["spectral_radius"] > 1.0 and analysis["poles"]
    assert api.get("/api/controller", headers=AUTH).json()["all_gains"]["torque"]["Tv"] == 0.003  # nothing changed
    r = api.put("/api/controller/gains", headers=h, json={"mode": "torque", "gains": {"Kp_tau": 4.0}})
    assert r.status_code == 200 and r.json()["analysis"]["stable"] is True, r.text
    assert (
        api.put("/api/controller/gains", headers=h, json={"mode": "torque", "gains": {"Kp_tau": 3.0}}).status_code
        == 200
    )


def _judged_on(monkeypatch: pytest.MonkeyPatch, snapshot: dict) -> None:
    """Make the gate read `snapshot` as the loop's gains: a request judged just before another landed."""
    monkeypatch.setattr(backend.gate, "all_gains", lambda client, joint=0: (snapshot["gains"], snapshot["all_gains"]))


def test_the_loop_applies_exactly_the_gains_the_gate_judged(api: TestClient, monkeypatch: pytest.MonkeyPatch) -> None:
    """Two overlapping requests: B is judged on the gains before A landed. The loop gets B's judged
    vector (every key), not B's override on top of A's unjudged gains."""
    h = lease_headers(api)
    before = api.get("/api/controller", headers=AUTH).json()
    assert before["all_gains"]["pid"]["Kp"] == 0.4
    forced = {"mode": "pid", "gains": {"Kp": 100, "Ki": 1000}, "force": True}
    try:
        assert api.put("/api/controller/gains", headers=h, json=forced).status_code == 200  # A lands
        _judged_on(monkeypatch, before)
        r = api.put("/api/controller/gains", headers=h, json={"mode": "pid", "gains": {"Kd": 0.08}})  # B
        assert r.status_code == 200 and r.json()["analysis"]["stable"] is True, r.text
        held = api.get("/api/controller", headers=AUTH).json()["all_gains"]["pid"]
        assert held == r.json()["gains"] == {**before["all_gains"]["pid"], "Kd": 0.08}
        # The same for a plan's gains: the loop runs the vector judged.
        monkeypatch.undo()
        assert api.put("/api/controller/gains", headers=h, json=forced).status_code == 200
        _judged_on(monkeypatch, before)
        sine = {"plan": {"kind": "sine", "duration_s": 2}, "controller": "pid", "gains": {"Kd": 0.08}}
        r = api.post("/api/experiments", headers=h, json=sine)
        assert r.status_code == 202, r.text
        running = api.get("/api/controller", headers=AUTH).json()["gains"]
        api.post(f"/api/experiments/{r.json()['run_id']}/abort", headers=h)
        assert running == {**before["all_gains"]["pid"], "Kd": 0.08}
    finally:
        monkeypatch.undo()
        back = {"mode": "pid", "gains": before["all_gains"]["pid"], "force": True}
        assert api.put("/api/controller/gains", headers=h, json=back).status_code == 200


def test_no_verdict_is_refused_unless_forced(api: TestClient) -> None:
    h = lease_headers(api)
    r = api.put("/api/controller/gains", headers=h, json={"mode": "p-only", "gains": {"Kp": 0}})
    assert r.status_code == 409 and "no stability verdict" in r.json()["detail"]["message"]
    assert r.json()["detail"]["analysis"] is None
    r = api.put("/api/controller/gains", headers=h, json={"mode": "p-only", "gains": {"Kp": 0}, "force": True})
    assert r.status_code == 200 and r.json()["analysis"] is None
    assert api.put("/api/controller/gains", headers=h, json={"mode": "p-only", "gains": {"Kp": 1.0}}).status_code == 200


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"mode": "pid-zn", "gains": {"Kp": -1.0}}, "Kp"),
        ({"mode": "pid-zn", "gains": {"bogus": 1.0}}, "bogus"),
        ({"mode": "lqr", "gains": {}}, "mode"),
        ({"mode": "pid-zn"}, "gains"),
    ],
)
def test_bad_gains_are_422_naming_the_field(api: TestClient, body: dict, field: str) -> None:
    h = lease_headers(api)
    r = api.put("/api/controller/gains", headers=h, json=body)
    assert r.status_code == 422 and field in str(r.json()["detail"])


def test_analysis_without_applying(api: TestClient) -> None:
    r = api.post("/api/analysis", headers=AUTH,
                 json={"mode": "pi-mbpi-paper", "gains": {}, "plant": {"B": 133.6}})  # fmt: skip
    a = r.json()
    assert r.status_code == 200 and a["stable"] is True
    assert a["char_poly"][5] == pytest.approx(203.2, rel=0.02)
    r = api.post("/api/analysis", headers=AUTH, json={"mode": "pid-zn", "gains": {"Kp": 0.4}})
    assert r.json()["stable"] is True and r.json()["phase_margin_deg"] > 0
    assert api.post("/api/analysis", headers=AUTH, json={"mode": "pid-zn", "plant": {"J": -1}}).status_code == 422


def test_setpoint_limits_and_torque_mode(api: TestClient) -> None:
    h = lease_headers(api)
    api.put("/api/controller/mode", headers=h, json={"mode": "pi-mbpi"})
    assert api.put("/api/setpoint", headers=h, json={"angle_rad": 0.2}).status_code == 200
    r = api.put("/api/setpoint", headers=h, json={"angle_rad": 2.5})
    assert r.status_code == 422 and "angle_rad" in r.json()["detail"]
    assert api.put("/api/setpoint", headers=h, json={}).status_code == 422
    assert api.put("/api/setpoint", headers=h, json={"torque_nm": 0.5}).status_code == 409
    api.put("/api/controller/mode", headers=h, json={"mode": "torque"})
    assert api.put("/api/setpoint", headers=h, json={"torque_nm": 0.5}).status_code == 200


def test_experiment_lifecycle(api: TestClient) -> None:
    h = lease_headers(api)
    sine = {"plan": {"kind": "sine", "duration_s": 5}, "controller": "pi-mbpi"}
    r = api.post("/api/experiments", headers=h, json=sine)
    assert r.status_code == 202
    run_id = r.json()["run_id"]
    cur = api.get("/api/experiments/current", headers=AUTH).json()
    assert cur["run_id"] == run_id and cur["active"] and cur["plan"]["kind"] == "sine"
    r = api.post("/api/experiments", headers=h, json={"plan": {"kind": "step"}, "controller": "pid-zn"})
    assert r.status_code == 409
    assert api.put("/api/controller/mode", headers=h, json={"mode": "pid-zn"}).status_code == 409
    assert api.post("/api/experiments/20261213T000000Z-abcdef/abort", headers=h).status_code == 409
    wait_for(lambda: api.get("/api/experiments/current", headers=AUTH).json()["t_s"] > 0.3)
    assert api.post(f"/api/experiments/{run_id}/abort", headers=h).status_code == 200
    cur = api.get("/api/experiments/current", headers=AUTH).json()
    assert not cur["active"] and cur["status"] == "aborted" and cur["run_id"] == run_id
    assert 0.3 < cur["t_s"] < 4.0 and cur["duration_s"] == 5.0  # where the abort stopped it, not the end
    assert cur["progress"] == pytest.approx(cur["t_s"] / 5.0)
    short = {"plan": {"kind": "sine", "duration_s": 0.2}, "controller": "pi-mbpi"}
    r = api.post("/api/experiments", headers=h, json=short)

    def completed() -> dict | None:
        c = api.get("/api/experiments/current", headers=AUTH).json()
        return c if c["status"] == "completed" else None

    done = wait_for(completed)
    assert done["run_id"] == r.json()["run_id"] and done["t_s"] == 0.2 and done["progress"] == 1.0


def test_plans_and_controllers_follow_the_one_rule(api: TestClient) -> None:
    """check_plan_controller: open-loop-step runs no controller, so "off" goes with it (as with the
    client and the CLI); a plan that runs one refuses off; a torque plan needs a torque loop."""
    h = lease_headers(api)
    r = api.post("/api/experiments", headers=h, json={"plan": {"kind": "open-loop-step"}, "controller": "off"})
    assert r.status_code == 202 and r.json()["active"], r.text
    api.post(f"/api/experiments/{r.json()['run_id']}/abort", headers=h)
    for body, named in [
        ({"plan": {"kind": "step"}, "controller": "off"}, "controller"),
        ({"plan": {"kind": "torque-step"}, "controller": "pid-zn"}, "controller"),
        ({"plan": {"kind": "open-loop-step"}, "controller": "pid", "gains": {"Kp": 1.0}}, "gains"),
    ]:
        r = api.post("/api/experiments", headers=h, json=body)
        assert r.status_code == 422 and r.json()["detail"].startswith(f"{named}: "), r.text


@pytest.mark.parametrize(
    ("plan", "field"),
    [
        ({"kind": "sine", "amplitude_rad": -1}, "amplitude_rad"),
        ({"kind": "warp"}, "kind"),
        ({"kind": "critical-gain"}, "kind"),
    ],
)
def test_bad_plans_are_422(api: TestClient, plan: dict, field: str) -> None:
    h = lease_headers(api)
    r = api.post("/api/experiments", headers=h, json={"plan": plan, "controller": "pi-mbpi"})
    assert r.status_code == 422 and field in r.json()["detail"]


def test_runs_list_get_and_download(api: TestClient, data_dir: Path) -> None:
    a = run_experiment(StepPlan(duration_s=2.0), "pid-zn", data_dir=data_dir)
    run_experiment(StepPlan(duration_s=2.0), "pi-mbpi", data_dir=data_dir)
    runs = api.get("/api/runs", headers=AUTH).json()
    assert len(runs) == 2
    only = api.get("/api/runs?controller=pid-zn", headers=AUTH).json()
    assert [r["run_id"] for r in only] == [a.run_id]
    one = api.get(f"/api/runs/{a.run_id}", headers=AUTH).json()
    assert one["metrics"]["rise_time_s"] == a.metrics["rise_time_s"] and one["meta"]["gains"]["Kp"] == 0.4
    csv = api.get(f"/api/runs/{a.run_id}/data?format=csv", headers=AUTH)
    assert csv.status_code == 200 and csv.text.splitlines()[0].startswith("t_s,")
    assert len(csv.text.splitlines()) == 1 + 4000
    h5 = api.get(f"/api/runs/{a.run_id}/data?format=hdf5", headers=AUTH)
    path = data_dir / "dl.h5"
    path.write_bytes(h5.content)
    with h5py.File(path) as f:
        assert f["signals/angle_rad"].shape == (4000,)
    assert api.get("/api/runs/20990101T000000Z-ffffff", headers=AUTH).status_code == 404
    sig = api.get(f"/api/runs/{a.run_id}/signals?channels=angle_rad,dp_cmd_kgcm2&max_samples=200", headers=AUTH)
    body = sig.json()
    assert sig.status_code == 200 and body["decimated"] and body["n"] == 200
    assert set(body["channels"]) == {"t_s", "angle_rad", "dp_cmd_kgcm2"}
    with h5py.File(a.path) as f:  # min/max kept: the peak of the decimated signal is the run's
        assert max(body["channels"]["angle_rad"]) == pytest.approx(float(f["signals/angle_rad"][:].max()))
    from app.studies.evaluate import Study
    from app.studies.sweep import run_sweep

    sweep = run_sweep(Study("pid-zn", {"kind": "sine", "duration_s": 1.0}), [{"Kp": 0.3}, {"Kp": 0.5}], data_dir,
                      workers=1)  # fmt: skip
    assert len(api.get("/api/runs", headers=AUTH).json()) == 2  # a sweep's points do not bury the runs
    points = api.get(f"/api/runs?sweep={sweep.sweep_id}", headers=AUTH).json()
    assert [p["metrics"]["iae"] > 0 for p in points] == [True, True]
    r = api.get(f"/api/runs/{points[0]['run_id']}/data", headers=AUTH)
    assert r.status_code == 409 and "keeps metrics, not signals" in r.json()["detail"]
    bad = api.get(f"/api/runs/{a.run_id}/signals?channels=warp_rad", headers=AUTH)
    assert bad.status_code == 422 and "channels: unknown warp_rad" in bad.json()["detail"]
    for evil in ("..%2F..%2Fetc%2Fpasswd", ".hidden", "a%2Fb"):
        assert api.get(f"/api/runs/{evil}/data", headers=AUTH).status_code in (404, 422)


def test_estop_needs_only_the_token_and_reset_needs_the_lease(api: TestClient) -> None:
    h = lease_headers(api)
    api.put("/api/controller/mode", headers=h, json={"mode": "pi-mbpi"})
    assert api.post("/api/estop", headers=AUTH).status_code == 200
    st = api.get("/api/state", headers=AUTH).json()
    assert st["trip"]["cause"] == "estop" and st["mode"] == "pi-mbpi" and st["law"] == "off"
    r = api.put("/api/controller/mode", headers=h, json={"mode": "pid-zn"})
    assert r.status_code == 409 and "tripped" in r.json()["detail"]
    assert api.post("/api/reset", headers=AUTH).status_code == 403
    assert api.post("/api/reset", headers=h).status_code == 200
    assert api.get("/api/state", headers=AUTH).json()["trip"] is None
    actions = [(e["action"], e["outcome"]) for e in api.get("/api/audit", headers=AUTH).json()]
    assert ("estop", "applied") in actions and ("mode", "refused") in actions and ("reset", "applied") in actions


def test_the_estop_is_audited_as_its_sender_not_as_the_lease_holder(api: TestClient) -> None:
    """Another's lease does not make the e-stop theirs: X-Operator names who pressed it. A stop is
    never refused over its name (it is cut to 64 characters); a change is (422 naming the header)."""
    lease_headers(api, "alice")
    assert api.post("/api/estop", headers={**AUTH, "X-Operator": "x" * 80}).status_code == 200
    entry = next(e for e in api.get("/api/audit", headers=AUTH).json() if e["action"] == "estop")
    assert entry["who"] == "x" * 64
    r = api.post("/api/queue/clear", headers={**AUTH, "X-Operator": "x" * 65})
    assert r.status_code == 422 and r.json()["detail"].startswith("X-Operator: 1 to 64 printable characters")
    assert api.post("/api/queue/pause", headers={**AUTH, "X-Operator": "x" * 65}).status_code == 200
    assert api.post("/api/estop", headers={**AUTH, "X-Operator": "bob at the rig"}).status_code == 200
    entry = next(e for e in api.get("/api/audit", headers=AUTH).json() if e["action"] == "estop")
    assert entry["who"] == "bob at the rig"
    assert api.post("/api/estop", headers=AUTH).status_code == 200
    entry = next(e for e in api.get("/api/audit", headers=AUTH).json() if e["action"] == "estop")
    assert entry["who"] == "token (bearer)"


def test_plant_on_the_simulator(api: TestClient) -> None:
    h = lease_headers(api)
    assert api.put("/api/plant", headers=h, json={"load_kg": 0.8}).status_code == 200
    time.sleep(0.05)
    assert api.get("/api/state", headers=AUTH).json()["inertia_kgm2"] == pytest.approx(0.036, rel=1e-3)
    assert api.put("/api/plant", headers=h, json={"T_C": 0.1, "hysteresis": 0.2}).status_code == 200
    assert api.put("/api/plant", headers=h, json={"T_C": -1}).status_code == 422
    assert api.put("/api/plant", headers=h, json={"load_kg": 0.0}).status_code == 200


def test_503_while_the_control_process_is_down(tmp_path: Path) -> None:
    settings = Settings(segment="softarm-nobody-here", token=TOKEN, data_dir=tmp_path)
    with TestClient(create_app(settings)) as api:
        assert api.get("/api/health", headers=AUTH).json()["status"] == "down"
        assert api.get("/api/state", headers=AUTH).status_code == 503
        h = lease_headers(api)
        assert api.put("/api/setpoint", headers=h, json={"angle_rad": 0.1}).status_code == 503
        assert api.get("/api/runs", headers=AUTH).status_code == 200  # the catalog does not need it


def test_cors_is_closed_by_default(api: TestClient) -> None:
    r = api.options("/api/health", headers={"Origin": "http://evil.example", "Access-Control-Request-Method": "GET"})
    assert "access-control-allow-origin" not in {k.lower() for k in r.headers}
    r = api.get("/api/health", headers={**AUTH, "Origin": "http://evil.example"})
    assert "access-control-allow-origin" not in {k.lower() for k in r.headers}


def test_cors_opens_only_to_configured_origins(segment: str, tmp_path: Path) -> None:
    settings = Settings(segment=segment, token=TOKEN, data_dir=tmp_path, cors_origins=["http://lab.example"])
    with TestClient(create_app(settings)) as api:
        ok = api.get("/api/health", headers={**AUTH, "Origin": "http://lab.example"})
        assert ok.headers.get("access-control-allow-origin") == "http://lab.example"
        other = api.get("/api/health", headers={**AUTH, "Origin": "http://evil.example"})
        assert "access-control-allow-origin" not in {k.lower() for k in other.headers}


def test_the_state_carries_the_adaptive_estimate_beside_the_model(api: TestClient) -> None:
    from drivers.params import JointParams

    h = lease_headers(api)
    assert api.get("/api/state", headers=AUTH).json()["estimate"] is None
    assert api.put("/api/controller/mode", headers=h, json={"mode": "pi-mbpi-adaptive"}).status_code == 200
    try:
        est = wait_for(lambda: api.get("/api/state", headers=AUTH).json()["estimate"], timeout_s=5.0)
        model = JointParams().stiffness_nm_per_rad
        assert est["A_ratio"] == 1.0 and est["model_A_r2_nm_per_rad"] == pytest.approx(model)  # at rest: the model
        assert est["A_r2_nm_per_rad"] == pytest.approx(model) and est["updates"] == 0
    finally:
        assert api.put("/api/controller/mode", headers=h, json={"mode": "off"}).status_code == 200
    wait_for(lambda: api.get("/api/state", headers=AUTH).json()["estimate"] is None, timeout_s=5.0)


def test_a_second_lifespan_of_one_app_shares_the_first_ones_tasks(segment: str, data_dir: Path) -> None:
    """Two test clients of one app (each its own event loop, as schemathesis runs one beside a
    fixture's): the queue is stepped by one runner, and the second's end closes nothing of the first."""
    app = create_app(Settings(segment=segment, token=TOKEN, data_dir=data_dir, lease_s=30.0))
    lock = data_dir / QUEUE_LOCK
    with TestClient(app) as first:
        wait_for(lambda: app.state.services.queue._lock_fd is not None, timeout_s=10)
        with TestClient(app) as second:
            assert second.get("/api/queue", headers=AUTH).status_code == 200
        assert open_locked(lock) is None  # still held: the first's runner steps the queue
        assert first.get("/api/queue", headers=AUTH).status_code == 200
    fd = open_locked(lock)  # the last lifespan's end let go of it
    assert fd is not None
    os.close(fd)


def test_a_rigs_run_is_listed_by_its_joint_with_every_joints_metrics(api: TestClient, data_dir: Path) -> None:
    from app.rigs.store import load_rig

    rig = load_rig("testbed-pair", None)
    second = rig.joints[1]
    run = run_experiment(StepPlan(duration_s=1.0), "pi-mbpi", plant=second.plant, model=second.controller_model(),
                         data_dir=data_dir, rig=rig, joint="second")  # fmt: skip
    run_experiment(StepPlan(duration_s=1.0), "pi-mbpi", data_dir=data_dir)
    listed = api.get("/api/runs?joint=second", headers=AUTH).json()
    assert [(r["run_id"], r["rig"], r["joint"]) for r in listed] == [(run.run_id, "testbed-pair", "second")]
    joints = listed[0]["metrics"]["joints"]
    assert set(joints) == {"first", "second"} and joints["second"]["iae"] == listed[0]["metrics"]["iae"]
    assert api.get("/api/runs?joint=x" + "y" * 40, headers=AUTH).status_code == 422  # too long: named, no 500
    csv = api.get(f"/api/runs/{run.run_id}/data?format=csv", headers=AUTH).text.splitlines()[0].split(",")
    assert csv[0] == "t_s" and {"first_angle_rad", "second_angle_rad"} <= set(csv)
