"""`softarm calibrate` on rigs nobody told softarm about: the sequence live through the server, the
fit, the profile in force, the runs after it naming it."""

from __future__ import annotations

import json
import os
import subprocess
import time
import uuid
from pathlib import Path

import httpx
import pytest

from app.experiments.catalog import Catalog
from app.ident.bench import hidden_rig
from tests.system.procs import SOFTARM, free_port, start_emulator, start_serve, stop, wait_for

pytestmark = pytest.mark.system
TOKEN = "calibrate-test-token-01"


def calibrate(port: int, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "SOFTARM_PORT": str(port), "SOFTARM_TOKEN": TOKEN}
    return subprocess.run([SOFTARM, "calibrate", *args], capture_output=True, text=True, env=env, timeout=300)


def serve(tmp_path: Path, port: int, *extra: str, rt: bool = False) -> subprocess.Popen[bytes]:
    os.environ["SOFTARM_TOKEN"] = TOKEN  # the supervisor's children share it
    try:
        name = f"cal-{uuid.uuid4().hex[:6]}"
        proc = start_serve(name, tmp_path / "data", port, *extra, rt=rt)
    finally:
        del os.environ["SOFTARM_TOKEN"]
    try:
        wait_for(lambda: _control_alive(port), timeout_s=60.0)
    except AssertionError:
        stop(proc)  # a server that never came up is not left behind
        raise
    return proc


def reset_a_startup_trip(port: int) -> None:
    """Reset the trips of the start-up (a loop stall while the other processes start: issue 13)
    until the loop has run 2 s without one; at most 20 s."""
    base, auth = f"http://127.0.0.1:{port}", {"Authorization": f"Bearer {TOKEN}"}
    quiet_since = time.monotonic()
    deadline = quiet_since + 20.0
    while time.monotonic() < deadline:
        if httpx.get(f"{base}/api/state", headers=auth).json().get("trip"):
            lease = httpx.post(f"{base}/api/lease", headers=auth, json={"holder": "test"}).json()["lease_id"]
            httpx.post(f"{base}/api/reset", headers={**auth, "X-Lease": lease})
            httpx.delete(f"{base}/api/lease", headers={**auth, "X-Lease": lease})
            quiet_since = time.monotonic()
        elif time.monotonic() - quiet_since > 2.0:
            return
        time.sleep(0.2)


def _state(port: int) -> dict:
    """The server's /api/state (what a failure reports: the trip and its cause)."""
    return dict(httpx.get(f"http://127.0.0.1:{port}/api/state", headers={"Authorization": f"Bearer {TOKEN}"}).json())


def _control_alive(port: int) -> bool:
    try:
        r = httpx.get(f"http://127.0.0.1:{port}/api/health", headers={"Authorization": f"Bearer {TOKEN}"})
    except httpx.HTTPError:
        return False
    return bool(r.status_code == 200 and r.json().get("control_alive"))


@pytest.mark.slow
def test_calibrate_over_the_testbed_driver_recovers_a_hidden_rig(tmp_path: Path) -> None:
    """A, B, D, T_C, J drawn within ±30 %, behind the UDP protocol: A r², B r and T_C within 5 %,
    D within 20 %, validation fit ≥ 90 % on the angle; the profile goes in force; later runs name it."""
    plant = hidden_rig(7)
    rig = tmp_path / "rig.json"
    rig.write_text(json.dumps({k: getattr(plant, k) for k in ("A", "B", "D", "T_C", "J")}))
    # The device's own command timeout is 50 ms; this test is about the fit, not a stall of a shared
    # 2-core machine's scheduler (CI tripped the device mid-sequence): both ends give the link 250 ms.
    emulator, addr = start_emulator(tmp_path, "--plant-file", str(rig), "--cmd-timeout-ms", "250")
    port = free_port()
    server = None
    # A live sequence over the link runs the loop in real time (SCHED_FIFO, its own CPU): without
    # it, two shared cores stalled the loop 50 ms (the device's command timeout) under the full
    # suite. A trip at start-up latches (by design) until reset.
    try:
        server = serve(tmp_path, port, "--driver", "testbed", "--testbed-addr", addr, "--testbed-timeout-ms", "250",
                       rt=True)  # fmt: skip
        reset_a_startup_trip(port)
        out = calibrate(port, "--quick", "--apply", "--rig", "hidden-7", "--json")
        assert out.returncode == 0, (out.stderr, _state(port).get("trip"))
        doc = json.loads(out.stdout)
        p, r = doc["params"], plant.r
        assert p["A"]["value"] * r**2 == pytest.approx(plant.A * r**2, rel=0.05)
        assert p["B"]["value"] * r == pytest.approx(plant.B * r, rel=0.05)
        assert p["T_C"]["value"] == pytest.approx(plant.T_C, rel=0.05)
        assert p["D"]["value"] == pytest.approx(plant.D, rel=0.2)
        assert doc["validation_fit_pct"]["angle_rad"] >= 90.0
        assert doc["applied"] and len(doc["run_ids"]) == 3
        base, auth = f"http://127.0.0.1:{port}", {"Authorization": f"Bearer {TOKEN}"}
        assert httpx.get(f"{base}/api/calibration", headers=auth).json()["calibration"] == doc["profile_id"]
        profile = json.loads((tmp_path / "data" / "calibrations" / f"{doc['profile_id']}.json").read_text())
        assert profile["rig"] == "hidden-7" and profile["runs"] == doc["run_ids"][:2]
        # a run after it names the profile its model came from
        lease = httpx.post(f"{base}/api/lease", headers=auth, json={"holder": "t"}).json()["lease_id"]
        started = httpx.post(f"{base}/api/experiments", headers={**auth, "X-Lease": lease},
                             json={"plan": {"kind": "step", "duration_s": 0.5}, "controller": "pid-zn"})  # fmt: skip
        assert started.status_code == 202, started.text
        run_id = started.json()["run_id"]
        catalog = Catalog(tmp_path / "data")
        entry = wait_for(lambda: (e := catalog.get(run_id)) is not None and e.status == "completed" and e, 30.0)
        assert entry.meta.calibration == doc["profile_id"]
        assert entry.meta.model["B"] == pytest.approx(profile["model"]["B"])
    finally:
        if server is not None:
            stop(server)
        emulator.kill()
        emulator.wait(10)


def test_calibrate_refuses_cleanly(tmp_path: Path) -> None:
    """No server, a wrong token, a lease another operator holds: one line, exit 2, no sequence
    started (the sequence itself: the testbed test above)."""
    port = free_port()
    out = calibrate(port, "--quick")
    assert out.returncode == 2 and "no softarm server answers" in out.stderr and out.stderr.count("\n") == 1
    server = serve(tmp_path, port, "--speed", "10")
    try:
        base, auth = f"http://127.0.0.1:{port}", {"Authorization": f"Bearer {TOKEN}"}
        env = {**os.environ, "SOFTARM_PORT": str(port), "SOFTARM_TOKEN": "not-the-token-9"}
        wrong = subprocess.run([SOFTARM, "calibrate"], capture_output=True, text=True, env=env, timeout=60)
        assert wrong.returncode == 2 and "refuses this token" in wrong.stderr
        held = httpx.post(f"{base}/api/lease", headers=auth, json={"holder": "the operator"}).json()["lease_id"]
        out = calibrate(port, "--quick")
        assert out.returncode == 2 and "lease:" in out.stderr and "the operator" in out.stderr
        httpx.delete(f"{base}/api/lease", headers={**auth, "X-Lease": held})
        assert httpx.get(f"{base}/api/calibration/sequence", headers=auth).json()["status"] == "idle"
    finally:
        stop(server)
