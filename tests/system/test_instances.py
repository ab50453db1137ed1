"""Two softarms never fight over a segment, a port or a rig; none outlives its supervisor.

One `softarm serve --headless` runs a plan for the first tests; every second start is refused in
one line (exit 2) and leaves it as it was; then its supervisor is killed with SIGKILL.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest

from app.experiments.catalog import Catalog
from app.experiments.plans import SinePlan
from app.experiments.runfile import read_run
from app.rt import locks, shm
from app.rt.client import ControlClient
from tests.system.procs import (
    alive,
    child_pid,
    events,
    free_port,
    softarms,
    start_control,
    start_emulator,
    start_serve,
    stop,
    wait_for,
)

pytestmark = pytest.mark.system


@dataclass
class First:
    """The instance already running, and what must not change about it."""

    name: str
    port: int
    data_dir: Path
    sup: subprocess.Popen[bytes]
    client: ControlClient
    inode: int
    control_pid: int
    plan_seq: float


@pytest.fixture(scope="module")
def first(tmp_path_factory: pytest.TempPathFactory) -> Iterator[First]:
    name = f"h1-first-{uuid.uuid4().hex[:6]}"
    data_dir = tmp_path_factory.mktemp("first")
    port = free_port()
    sup = start_serve(name, data_dir, port)
    client = ControlClient(name)
    assert client.start_plan(SinePlan(duration_s=600.0), "pi-mbpi", run_id="first-plan").applied
    st = client.state()
    yield First(name, port, data_dir, sup, client, client.seg.inode, client.seg.writer_pid, st["plan_seq"])
    client.close()
    stop(sup, timeout_s=30.0)


def untouched(f: First) -> None:
    """The first instance goes on as if nothing had happened."""
    assert f.sup.poll() is None
    assert os.stat(shm.segment_path(f.name)).st_ino == f.inode
    seg = shm.SegmentReader(f.name, writable=False)
    assert seg.writer_pid == f.control_pid == child_pid(f.data_dir, "control") and seg.writer_alive()
    st = seg.read_state()
    seg.close()
    assert st["plan_status"] == 1.0 and st["plan_seq"] == f.plan_seq  # its plan still running
    assert [e["event"] for e in events(f.data_dir)] == ["started"] * 3  # no hung, died or restarted
    assert (h := locks.holder_of(locks.segment_lock_path(f.name, locks.SUPERVISOR))) and h.pid == f.sup.pid


def refused(r: subprocess.CompletedProcess[str], *expected: str) -> str:
    """Exit 2, nothing on stdout (no panel URL), one line on stderr naming what it must."""
    assert r.returncode == 2, r.stderr
    assert r.stdout == ""
    line = r.stderr.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in line, r.stderr
    for text in expected:
        assert text in line, line
    return line


def test_a_second_start_on_the_same_segment_is_refused(first: First) -> None:
    serve, control = softarms(
        (["serve", "--headless", "--name", first.name, "--no-rt", "--data-dir", str(first.data_dir)],
         {"SOFTARM_PORT": str(free_port())}),
        (["control", "--name", first.name, "--no-rt"], {}),
    )  # fmt: skip
    refused(serve, f"--name {first.name}", f"pid {first.sup.pid}", f"kill {first.sup.pid}", "another --name")
    refused(control, f"--name {first.name}", f"pid {first.sup.pid}")
    untouched(first)


def test_a_second_start_on_a_port_in_use_is_refused(first: First, tmp_path: Path) -> None:
    # Two names: run in parallel on one name, the two starts would race for its segment's claim.
    other, another = (f"h1-{w}-{uuid.uuid4().hex[:6]}" for w in ("other", "another"))
    # The 3D view's port, where some other program listens: named by its pid (here: this test's).
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        serve, run = softarms(
            (["serve", "--headless", "--name", other, "--no-rt", "--data-dir", str(tmp_path)],
             {"SOFTARM_PORT": str(first.port)}),
            (["run", "--name", another, "--no-rt", "--data-dir", str(tmp_path / "run")],
             {"SOFTARM_PORT": str(free_port()), "SOFTARM_VISER_PORT": str(busy)}),
        )  # fmt: skip
    refused(serve, f"SOFTARM_PORT {first.port}", f"pid {first.sup.pid}", "set another SOFTARM_PORT")
    refused(run, f"SOFTARM_VISER_PORT {busy}", f"pid {os.getpid()}")
    for name in (other, another):
        assert not shm.segment_path(name).exists()
    assert not (tmp_path / "supervisor.jsonl").exists() and not (tmp_path / "run" / "supervisor.jsonl").exists()
    untouched(first)


@pytest.mark.slow
def test_no_child_outlives_a_killed_supervisor(first: First) -> None:
    """kill -9 of the supervisor: its children stop on their own, the plan's run is kept (aborted)."""
    untouched(first)
    client = first.client
    assert client.record(True, run_id="first-free").applied
    start = int(client.state()["plan_start_index"])
    wait_for(lambda: client.seg.head - client.state()["record_start_index"] > 4000)
    children = {c: child_pid(first.data_dir, c) for c in ("control", "recorder", "api")}
    os.kill(first.sup.pid, signal.SIGKILL)
    first.sup.wait(10)
    wait_for(lambda: not any(alive(p) for p in children.values()), timeout_s=15.0)
    head = client.seg.head
    catalog = Catalog(first.data_dir)
    for run_id in ("first-plan", "first-free"):
        entry = catalog.get(run_id)
        assert entry is not None and entry.status == "aborted", entry
        t = read_run(entry.path)[1]["t_s"]
        assert t.size > 3000 and np.all(np.diff(t) > 0)
    assert read_run(catalog.get("first-plan").path)[1]["t_s"].size == head - start  # type: ignore[union-attr]
    # Nothing is held any more: the same segment and port start again.
    assert locks.port_free("127.0.0.1", first.port) and not shm.segment_path(first.name).exists()
    again = start_serve(first.name, first.data_dir, first.port)
    try:
        token_free = {"Authorization": "Bearer x"}
        wait_for(lambda: _answers(f"http://127.0.0.1:{first.port}/api/health", token_free), timeout_s=60.0)
    finally:
        stop(again, timeout_s=30.0)
    assert again.returncode == 0


def test_a_control_process_holds_its_segment_and_its_testbed(tmp_path: Path) -> None:
    """A standalone `softarm control` on the testbed: its segment and its device are its own."""
    emulator_log = tmp_path / "emulator.log"
    emulator, addr = start_emulator(tmp_path, "--log-level", "INFO", log_path=emulator_log)
    name = f"h1-rig-{uuid.uuid4().hex[:6]}"
    control = start_control(name, "--driver", "testbed", "--testbed-addr", addr)
    try:
        inode = os.stat(shm.segment_path(name)).st_ino
        port = addr.rpartition(":")[2]
        ctl, serve, same = softarms(
            (["control", "--name", f"h1-rig2-{uuid.uuid4().hex[:6]}", "--no-rt", "--driver", "testbed",
              "--testbed-addr", f"localhost:{port}"], {}),  # one device, however its address is spelt
            (["serve", "--headless", "--name", f"h1-rig3-{uuid.uuid4().hex[:6]}", "--no-rt", "--data-dir",
              str(tmp_path), "--driver", "testbed", "--testbed-addr", addr], {"SOFTARM_PORT": str(free_port())}),
            (["serve", "--headless", "--name", name, "--no-rt", "--data-dir", str(tmp_path)],
             {"SOFTARM_PORT": str(free_port())}),
        )  # fmt: skip
        refused(ctl, "--testbed-addr", f"pid {control.pid}", f"segment {name!r}")
        refused(serve, "--testbed-addr", f"pid {control.pid}")
        refused(same, f"--name {name}", f"pid {control.pid}", f"kill {control.pid}", "softarm control")
        assert os.stat(shm.segment_path(name)).st_ino == inode and control.poll() is None
        assert emulator_log.read_text().count(" session ") == 1  # the refused ones never reached the device
    finally:
        stop(control)
        stop(emulator)


def _answers(url: str, headers: dict[str, str]) -> bool:
    try:
        return httpx.get(url, headers=headers).status_code in (200, 401, 403)
    except httpx.HTTPError:
        return False
