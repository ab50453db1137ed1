"""`softarm calibrate` on rigs nobody told softarm about: the sequence live through the server, the
fit, the profile in force, the runs after it naming it."""

from __future__ import annotations

import json
import os
import subprocess
import uuid
from pathlib import Path

import httpx
import pytest

from app import cli
from app.experiments.catalog import Catalog
from app.ident.bench import hidden_rig
from app.rt import shm
from app.settings import Settings
from backend.main import create_app
from tests.system.procs import SOFTARM, ServedApp, free_port, start_control, start_emulator, start_serve, stop, wait_for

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
@pytest.mark.serial  # the loop at SCHED_FIFO on its own CPU and the emulator on the other: nothing else beside
def test_calibrate_over_the_testbed_driver_recovers_a_hidden_rig(tmp_path: Path) -> None:
    """From a cold start of the emulator and of `softarm serve` on the testbed driver, as a lab brings
    its rig up: no trip, no reset, the full sequence (85 s of rig time). A, B, D, T_C, J drawn within
    ±30 %, behind the UDP protocol: A r², B r and T_C within 5 %, D within 20 %, validation fit ≥ 90 %
    on the angle; the profile goes in force; later runs name it. At the device, no command timeout
    and no gap of 20 ms between two commands in all that time (the link's defaults at both ends)."""
    plant = hidden_rig(7)
    rig = tmp_path / "rig.json"
    rig.write_text(json.dumps({k: getattr(plant, k) for k in ("A", "B", "D", "T_C", "J")}))
    emulator, addr = start_emulator(tmp_path, "--plant-file", str(rig))
    port = free_port()
    server = None
    try:
        server = serve(tmp_path, port, "--driver", "testbed", "--testbed-addr", addr, rt=True)
        assert _state(port).get("trip") is None  # the bring-up tripped nothing: no reset before the sequence
        out = calibrate(port, "--apply", "--rig", "hidden-7", "--json")
        assert out.returncode == 0, (out.stderr, _state(port).get("trip"))
        doc = json.loads(out.stdout)
        p, r = doc["params"], plant.r
        assert p["A"]["value"] * r**2 == pytest.approx(plant.A * r**2, rel=0.05)
        assert p["B"]["value"] * r == pytest.approx(plant.B * r, rel=0.05)
        assert p["T_C"]["value"] == pytest.approx(plant.T_C, rel=0.05)
        assert p["D"]["value"] == pytest.approx(plant.D, rel=0.2)
        assert doc["validation_fit_pct"]["angle_rad"] >= 90.0
        assert doc["applied"] and len(doc["run_ids"]) == 4
        base, auth = f"http://127.0.0.1:{port}", {"Authorization": f"Bearer {TOKEN}"}
        assert httpx.get(f"{base}/api/calibration", headers=auth).json()["calibration"] == doc["profile_id"]
        profile = json.loads((tmp_path / "data" / "calibrations" / f"{doc['profile_id']}.json").read_text())
        assert profile["rig"] == "hidden-7" and profile["runs"] == doc["run_ids"][:3]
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
        assert _state(port).get("trip") is None
    finally:
        if server is not None:
            stop(server)
        counters = emulator.stop()
    assert counters is not None and counters["sessions"] == 1
    assert counters["cmd_timeouts"] == 0 and counters["cmd_gaps_20ms"] == 0, counters


def test_calibrate_refuses_cleanly(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    """No server, a wrong token, a lease another operator holds: one line, exit 2, no sequence
    started (the sequence itself: the testbed test above). The command runs in this process (its
    main, as the console script calls it) against a real API server and control process."""
    port = free_port()

    def calibrate_here(*args: str, token: str = TOKEN) -> tuple[int, str]:
        monkeypatch.setenv("SOFTARM_PORT", str(port))
        monkeypatch.setenv("SOFTARM_TOKEN", token)
        code = cli.main(["calibrate", *args])
        return code, capsys.readouterr().err

    code, err = calibrate_here("--quick")
    assert code == 2 and "no softarm server answers" in err and err.count("\n") == 1
    name = f"cal-{uuid.uuid4().hex[:6]}"
    control = start_control(name, "--speed", "10")
    try:
        settings = Settings(segment=name, token=TOKEN, data_dir=tmp_path / "data")
        with ServedApp(create_app(settings), port=port) as served:
            base, auth = served.url, {"Authorization": f"Bearer {TOKEN}"}
            code, err = calibrate_here(token="not-the-token-9")
            assert code == 2 and "refuses this token" in err and err.count("\n") == 1
            held = httpx.post(f"{base}/api/lease", headers=auth, json={"holder": "the operator"}).json()["lease_id"]
            code, err = calibrate_here("--quick")
            assert code == 2 and "lease:" in err and "the operator" in err and err.count("\n") == 1
            httpx.delete(f"{base}/api/lease", headers={**auth, "X-Lease": held})
            assert httpx.get(f"{base}/api/calibration/sequence", headers=auth).json()["status"] == "idle"
    finally:
        stop(control)
        shm.segment_path(name).unlink(missing_ok=True)


def test_calibrate_one_joint_of_a_rig_while_the_other_holds(tmp_path: Path) -> None:
    """`softarm calibrate --joint second --quick --apply` on the live testbed-pair: the sequence runs
    on that joint (its runs are its), the fit finds its own inertia (0.02 kg·m², not the first's
    0.0085), the profile goes in force on it alone; a joint the rig lacks is one line, exit 2."""
    port = free_port()
    proc = serve(tmp_path, port, "--speed", "max", "--rig", "testbed-pair")
    auth = {"Authorization": f"Bearer {TOKEN}"}
    try:
        bad = calibrate(port, "--quick", "--joint", "third")
        assert bad.returncode == 2 and bad.stderr.strip().splitlines() == [
            "softarm: error: --joint: no joint 'third' here; the rig's joints: first, second"
        ], bad.stderr
        out = calibrate(port, "--quick", "--apply", "--joint", "second", "--json")
        assert out.returncode == 0, (out.stderr, _state(port))
        result = json.loads(out.stdout)
        assert result["applied"] and abs(result["params"]["J"]["value"] - 0.02) < 0.006, result["params"]["J"]
        base = f"http://127.0.0.1:{port}"
        second = httpx.get(f"{base}/api/calibration?joint=second", headers=auth).json()
        first = httpx.get(f"{base}/api/calibration", headers=auth).json()
        assert second["calibration"] == result["profile_id"] and first["calibration"] is None
        assert first["model"]["J"] == 0.0085 and second["model"]["J"] == pytest.approx(result["params"]["J"]["value"])
        catalog = Catalog(tmp_path / "data")
        try:
            assert {catalog.get(r).meta.joint for r in result["run_ids"]} == {"second"}  # type: ignore[union-attr]
        finally:
            catalog.close()
    finally:
        stop(proc)
