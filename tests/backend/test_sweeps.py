"""Sweeps started from the server: none outlives it, and no file on disk breaks their listing."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import psutil
import pytest
from fastapi.testclient import TestClient

from app.settings import Settings
from backend.main import create_app
from backend.sweeps import SweepJobs
from tests.backend.conftest import AUTH, TOKEN
from tests.system.procs import alive, wait_for

# A sweep that runs for minutes (1.5 s a point on two workers): only stopping it ends it early.
LONG = ["--controller", "pid", "--plan", "sine", "--plan-set", "duration_s=600", "--grid", "Kp=0.1:1:200"]

STARTS_A_SWEEP = """
import sys, time
from pathlib import Path
from backend.sweeps import SweepJobs
job = SweepJobs(Path(sys.argv[1])).start("r3-orphan", sys.argv[2:], 200, Path(sys.argv[1]))
print(job.proc.pid, flush=True)
time.sleep(600)
"""


def _with_workers(pid: int) -> list[int]:
    """The sweep process and its pool's workers, once the pool has started."""
    procs = [pid, *(c.pid for c in psutil.Process(pid).children(recursive=True))]
    return procs if len(procs) >= 2 else []


@pytest.mark.system
def test_a_sweep_dies_with_the_server_that_started_it(tmp_path: Path) -> None:
    """kill -9 of the server: the sweep and every worker of its pool stop on their own."""
    server = subprocess.Popen([sys.executable, "-c", STARTS_A_SWEEP, str(tmp_path), *LONG], stdout=subprocess.PIPE)
    assert server.stdout is not None
    sweep = int(server.stdout.readline())
    server.stdout.close()
    try:
        procs = wait_for(lambda: _with_workers(sweep), timeout_s=60)
        os.kill(server.pid, signal.SIGKILL)
        server.wait(10)
        wait_for(lambda: not any(alive(p) for p in procs), timeout_s=15)
    finally:
        if server.poll() is None:
            server.kill()
            server.wait(10)
        if alive(sweep):
            os.killpg(sweep, signal.SIGKILL)  # it leads its own process group, its workers with it


@pytest.mark.system
def test_the_servers_shutdown_stops_its_sweeps(segment: str, data_dir: Path) -> None:
    body = {"controller": "pid", "plan": {"kind": "sine", "duration_s": 600}, "grid": ["Kp=0.1:1:200"]}
    with TestClient(create_app(Settings(segment=segment, token=TOKEN, data_dir=data_dir))) as api:
        r = api.post("/api/sweeps", headers=AUTH, json=body)
        assert r.status_code == 202, r.text
        jobs: SweepJobs = api.app.state.services.sweeps  # type: ignore[attr-defined]
        proc = jobs._jobs[r.json()["sweep_id"]].proc
        procs = wait_for(lambda: _with_workers(proc.pid), timeout_s=60)
    # The lifespan's shutdown has stopped it, and signalled its workers (they exit a moment later).
    assert proc.poll() is not None
    wait_for(lambda: not any(alive(p) for p in procs), timeout_s=10)


BAD_DOCS = {
    "r3-infinity": '{"sweep_id": "r3-infinity", "points": 2, "wall_s": Infinity}',
    "r3-nan-inside": '{"sweep_id": "r3-nan-inside", "points": 2, "wall_s": 1.0, "study": {"Kp": NaN}}',
    "r3-overflow": '{"sweep_id": "r3-overflow", "points": 2, "wall_s": 1e999}',
    "r3-not-json": '{"sweep_id": ',
    "r3-a-list": "[1, 2]",
    "r3-unreadable": '{"sweep_id": "r3-unreadable", "points": 2, "wall_s": 1.0}',
}


def test_a_sweep_json_that_is_not_a_sweeps_is_a_failed_sweep_never_a_500(
    api: TestClient, data_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for sweep_id, text in {**BAD_DOCS, "r3-good": '{"sweep_id": "r3-good", "points": 2, "wall_s": 1.5}'}.items():
        (data_dir / "sweeps" / sweep_id).mkdir(parents=True)
        (data_dir / "sweeps" / sweep_id / "sweep.json").write_text(text)
    unreadable = data_dir / "sweeps" / "r3-unreadable" / "sweep.json"
    read_text = Path.read_text

    def failing_read(self: Path, *args: object, **kwargs: object) -> str:
        if self == unreadable:
            raise PermissionError(13, "Permission denied", str(self))
        return read_text(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(Path, "read_text", failing_read)
    r = api.get("/api/sweeps", headers=AUTH)
    assert r.status_code == 200, r.text
    listed = {s["sweep_id"]: s for s in json.loads(r.text)}
    assert listed["r3-good"]["status"] == "completed" and listed["r3-good"]["wall_s"] == 1.5
    for sweep_id in BAD_DOCS:
        assert listed[sweep_id]["status"] == "failed" and "sweep.json" in listed[sweep_id]["detail"], sweep_id
        one = api.get(f"/api/sweeps/{sweep_id}", headers=AUTH)
        assert one.status_code == 200 and one.json()["status"] == "failed", (sweep_id, one.text)
