"""`softarm serve --headless` as a user runs it: REST and WebSocket over real sockets."""

from __future__ import annotations

import asyncio
import itertools
import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import websockets

from app.rt import shm
from backend.telemetry import FRAME_MAX_BYTES, decode_binary
from tests.system.procs import start_stack, stop, wait_for

pytestmark = pytest.mark.system

TOKEN = "serve-test-token-0123"
ROOT = Path(__file__).resolve().parents[2]


def _start(data_dir: Path) -> tuple[subprocess.Popen[bytes], str, str]:
    return start_stack("serve", data_dir, TOKEN, "--headless", "--speed", "max")


def _stop(proc: subprocess.Popen[bytes], name: str) -> None:
    stop(proc, timeout_s=30.0)
    shm.segment_path(name).unlink(missing_ok=True)


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[tuple[str, Path, str]]:
    """A server of its own (for a test that kills part of it)."""
    proc, url, name = _start(tmp_path)
    yield url, tmp_path, name
    _stop(proc, name)


@pytest.fixture(scope="module")
def _shared(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path, str]]:
    data_dir = tmp_path_factory.mktemp("serve")
    proc, url, name = _start(data_dir)
    yield url, data_dir, name
    _stop(proc, name)


@pytest.fixture
def shared(_shared: tuple[str, Path, str]) -> Iterator[tuple[str, Path, str]]:
    """One server for the tests that leave it as they found it: after each, no plan runs, no trip
    is latched and nobody holds the lease (each server start costs 5–7 s of the suite)."""
    yield _shared
    url = _shared[0]
    auth = {"Authorization": f"Bearer {TOKEN}"}
    lease = httpx.post(f"{url}/api/lease", headers=auth, json={"holder": "teardown", "force": True}).json()
    h = {**auth, "X-Lease": lease["lease_id"]}
    current = httpx.get(f"{url}/api/experiments/current", headers=auth).json()
    if current.get("active"):
        httpx.post(f"{url}/api/experiments/{current['run_id']}/abort", headers=h)
    wait_for(lambda: not httpx.get(f"{url}/api/state", headers=auth).json()["plan_active"], timeout_s=30.0)
    httpx.post(f"{url}/api/reset", headers=h)
    assert httpx.delete(f"{url}/api/lease", headers=h).status_code == 200


def test_telemetry_over_a_real_websocket(shared) -> None:
    url, _, _ = shared
    ws_url = url.replace("http", "ws") + f"/ws/telemetry?token={TOKEN}&rate_hz=50"

    async def read() -> list[dict]:
        # websockets' default max_size (1 MiB): a frame never passes it, whatever the client's backlog
        async with websockets.connect(ws_url) as ws:
            hello = json.loads(await ws.recv())
            assert hello["type"] == "hello"
            return [decode_binary(await ws.recv()) for _ in range(20)]

    frames = asyncio.run(read())
    n = sum(f["data"].shape[1] for f in frames)
    assert n > 1000  # --speed max: far more than 2 kHz worth of samples per second
    t = frames[-1]["data"][0]
    assert t[-1] > t[0]
    # Each sample's time exact on the wire: a whole number of 0.5 ms periods (gaps of lost samples
    # are whole periods too) to the float32 resolution of its offset in the frame, ~0.1 µs; float32
    # times alone miss by ~1 µs at 10 s of uptime and by 0.25 ms at 4096 s.
    for f in frames:
        times = f["data"][0]
        if times.size:
            tol = 2.0 * float(np.spacing(np.float32(times[-1] - times[0]))) + 1e-9
            off = np.abs(times / 0.0005 - np.round(times / 0.0005)) * 0.0005
            assert np.max(off) <= tol, (times[0], np.max(off), tol)


def test_a_backlog_goes_in_frames_under_1_mib_that_continue_each_other(shared) -> None:
    """A JSON client at 0.5 Hz (its buffer holds 16 000 samples: ~6 MB of JSON at once, before):
    every frame stays within FRAME_MAX_BYTES, and the frames of one backlog continue each other
    (each starts at the ring index where the last ended); a decimated client gets at most what fits."""
    url, _, _ = shared
    base = url.replace("http", "ws") + f"/ws/telemetry?token={TOKEN}"

    async def read(query: str, n: int) -> list[str | bytes]:
        async with websockets.connect(base + query) as ws:  # the default max_size: 1 MiB
            assert json.loads(await ws.recv())["type"] == "hello"
            return [await asyncio.wait_for(ws.recv(), timeout=10.0) for _ in range(n)]

    raw = asyncio.run(read("&format=json&rate_hz=0.5", 8))
    frames = [json.loads(m) for m in raw]
    assert all(len(m) <= FRAME_MAX_BYTES for m in raw)
    assert max(f["n"] for f in frames) > 1000  # --speed max: each backlog is thousands of samples
    for a, b in itertools.pairwise(frames):
        if b["lost"] == 0:
            assert b["first_index"] == a["first_index"] + a["n"]
    big = asyncio.run(read("&format=json&rate_hz=1&max_samples=100000", 2))
    assert all(len(m) <= FRAME_MAX_BYTES and json.loads(m)["decimated"] for m in big)


def test_the_lease_between_two_clients(shared) -> None:
    url, _, _ = shared
    auth = {"Authorization": f"Bearer {TOKEN}"}
    with httpx.Client(base_url=url, headers=auth) as a, httpx.Client(base_url=url, headers=auth) as b:
        la = a.post("/api/lease", json={"holder": "a"}).json()["lease_id"]
        assert b.post("/api/lease", json={"holder": "b"}).status_code == 409
        assert b.put("/api/setpoint", json={"angle_rad": 0.1}).status_code == 403
        assert a.put("/api/controller/mode", json={"mode": "pi-mbpi"}, headers={"X-Lease": la}).status_code == 200
        assert b.post("/api/estop").status_code == 200  # anyone who can see can stop


def test_the_scripted_example_runs_the_papers_experiments(shared, tmp_path: Path) -> None:
    url, _, _ = shared
    out = tmp_path / "downloads"
    r = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "scripted_experiments.py"), "--url", url, "--token", TOKEN,
         "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 1 + 6 and all("completed" in line for line in lines[1:])
    assert len(list(out.glob("*.csv"))) == 6


def test_killing_the_api_server_mid_run_loses_nothing(stack) -> None:
    url, data_dir, _ = stack
    auth = {"Authorization": f"Bearer {TOKEN}"}
    lease = httpx.post(f"{url}/api/lease", headers=auth, json={"holder": "k"}).json()["lease_id"]
    h = {**auth, "X-Lease": lease}
    r = httpx.post(f"{url}/api/experiments", headers=h, json={"plan": {"kind": "sine", "duration_s": 60.0},
                                                                 "controller": "pi-mbpi"})  # fmt: skip
    run_id = r.json()["run_id"]
    events = [json.loads(x) for x in (data_dir / "supervisor.jsonl").read_text().splitlines()]
    api_pid = next(e["pid"] for e in events if e["child"] == "api" and e["event"] == "started")
    os.kill(api_pid, signal.SIGKILL)

    def restarted() -> bool:
        evs = [json.loads(x) for x in (data_dir / "supervisor.jsonl").read_text().splitlines()]
        return any(e["child"] == "api" and e["event"] == "restarted" for e in evs)

    wait_for(restarted)

    def listed() -> dict | None:
        try:
            r = httpx.get(f"{url}/api/runs/{run_id}", headers=auth)
        except httpx.HTTPError:
            return None
        return r.json() if r.status_code == 200 and r.json()["status"] == "completed" else None

    run = wait_for(listed, timeout_s=120.0)
    assert run["duration_s"] == pytest.approx(60.0, abs=0.01)
    assert run["metrics"]["phase_lag_deg"] is not None


def test_a_runs_file_lists_the_commands_of_its_time(shared) -> None:
    url, _, _ = shared
    auth = {"Authorization": f"Bearer {TOKEN}"}
    lease = httpx.post(f"{url}/api/lease", headers=auth, json={"holder": "cmd"}).json()["lease_id"]
    h = {**auth, "X-Lease": lease}
    long_sine = {"plan": {"kind": "sine", "duration_s": 600.0}, "controller": "pi-mbpi"}
    run_id = httpx.post(f"{url}/api/experiments", headers=h, json=long_sine).json()["run_id"]
    wait_for(lambda: httpx.get(f"{url}/api/runs/{run_id}", headers=auth).status_code == 200)
    httpx.post(f"{url}/api/estop", headers=auth)  # anyone may stop it; the run ends aborted

    def ended() -> dict | None:
        r = httpx.get(f"{url}/api/runs/{run_id}", headers=auth).json()
        return r if r["status"] == "aborted" else None

    run = wait_for(ended, timeout_s=60.0)
    actions = [c["action"] for c in run["meta"]["commands"]]
    assert "estop" in actions


def test_a_run_is_one_event_per_fact_and_saved_is_said(shared) -> None:
    """One run_started (with its run_id, plan and controller), one run_finished and, once the
    recorder has written it, one run_saved: by then the catalog lists the run as finished."""
    url, _, _ = shared
    auth = {"Authorization": f"Bearer {TOKEN}"}
    lease = httpx.post(f"{url}/api/lease", headers=auth, json={"holder": "events"}).json()["lease_id"]
    h = {**auth, "X-Lease": lease}

    async def watch() -> tuple[str, list[dict], dict]:
        async with websockets.connect(url.replace("http", "ws") + f"/ws/events?token={TOKEN}") as ws:
            plan = {"plan": {"kind": "sine", "duration_s": 3.0}, "controller": "pid-zn"}
            run_id = httpx.post(f"{url}/api/experiments", headers=h, json=plan).json()["run_id"]
            events: list[dict] = []
            while not any(e["type"] == "run_saved" and e.get("run_id") == run_id for e in events):
                events.append(json.loads(await asyncio.wait_for(ws.recv(), timeout=60.0)))
            listed = httpx.get(f"{url}/api/runs/{run_id}", headers=auth).json()  # at once, no waiting
            return run_id, events, listed

    run_id, events, listed = asyncio.run(watch())
    mine = [e for e in events if e.get("run_id") == run_id]
    assert [e["type"] for e in mine] == ["run_started", "run_finished", "run_saved"], mine
    started = mine[0]
    assert (started["plan"], started["controller"], started["kind"]) == ("sine", "pid-zn", "plan")
    assert mine[1]["status"] == "completed" and mine[2]["status"] == "completed"
    assert listed["status"] == "completed" and listed["run_id"] == run_id


def test_a_sweep_from_the_server_runs_off_the_loop_and_is_listed(shared) -> None:
    url, _, _ = shared
    auth = {"Authorization": f"Bearer {TOKEN}"}
    body = {"controller": "pid-zn", "plan": {"kind": "sine", "duration_s": 1.0}, "grid": ["Kp=0.3:0.5:3"],
            "analysis": True}  # fmt: skip
    bad = httpx.post(f"{url}/api/sweeps", headers=auth, json={**body, "grid": ["Kp_pos=1:2:2"]})
    assert bad.status_code == 422 and "Kp_pos" in bad.json()["detail"]
    assert httpx.post(f"{url}/api/sweeps", json=body).status_code == 401
    r = httpx.post(f"{url}/api/sweeps", headers=auth, json=body)
    assert r.status_code == 202 and r.json()["status"] == "running" and r.json()["points"] == 3
    sweep_id = r.json()["sweep_id"]
    done = wait_for(lambda: (s := httpx.get(f"{url}/api/sweeps/{sweep_id}", headers=auth).json())["status"]
                    != "running" and s, timeout_s=60)  # fmt: skip
    assert done["status"] == "completed" and done["spec"]["points"] == 3, done
    rows = httpx.get(f"{url}{done['summary_url']}", headers=auth).text.splitlines()
    assert len(rows) == 4 and rows[0].startswith("index,Kp,stable")
    assert [s["sweep_id"] for s in httpx.get(f"{url}/api/sweeps", headers=auth).json()] == [sweep_id]
    points = httpx.get(f"{url}/api/runs?sweep={sweep_id}", headers=auth).json()
    assert len(points) == 3 and all(p["metrics"]["iae"] > 0 for p in points)
    assert httpx.get(f"{url}/api/sweeps/20990101T000000Z-000000", headers=auth).status_code == 404


def test_relay_auto_tuning_live_proposes_gains(shared) -> None:
    """The relay experiment on the running process: K_crit, T_crit and ZN gains in the run's metrics."""
    from app.experiments.plans import RelayPlan
    from app.experiments.runner import run_metrics, simulate_plan

    url, _, _ = shared
    auth = {"Authorization": f"Bearer {TOKEN}"}
    lease = httpx.post(f"{url}/api/lease", headers=auth, json={"holder": "relay", "force": True}).json()["lease_id"]
    h = {**auth, "X-Lease": lease}
    r = httpx.post(f"{url}/api/experiments", headers=h, json={"plan": {"kind": "relay"}, "controller": "pid"})
    assert r.status_code == 202, r.text
    run_id = r.json()["run_id"]

    def done() -> dict | None:
        got = httpx.get(f"{url}/api/runs/{run_id}", headers=auth)
        return got.json() if got.status_code == 200 and got.json()["status"] == "completed" else None

    run = wait_for(done, timeout_s=60)
    m = run["metrics"]
    headless = run_metrics(simulate_plan(RelayPlan(), "pid"))
    assert m["K_crit"] == pytest.approx(headless["K_crit"], rel=0.15) and m["relay_cycles"] >= 10
    assert m["T_crit_s"] == pytest.approx(headless["T_crit_s"], rel=0.1)
    assert set(m["zn_pid"]) == {"Kp", "Ki", "Kd"} and m["zn_pid"]["Kp"] == pytest.approx(0.6 * m["K_crit"])
