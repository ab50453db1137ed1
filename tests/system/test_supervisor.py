"""`softarm run`'s process management with real processes: order, restarts, clean stop."""

from __future__ import annotations

import os
import signal
import subprocess
import uuid
from pathlib import Path

import pytest

from app.control.layout import Law
from app.rt import locks, shm
from app.rt.client import ControlClient
from tests.system.procs import SOFTARM, child_pid, events, free_port, wait_for

pytestmark = pytest.mark.system


def test_run_supervises_restarts_and_stops_cleanly(tmp_path: Path) -> None:
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    env = {**os.environ, "SOFTARM_PORT": str(free_port())}
    sup = subprocess.Popen(
        [SOFTARM, "serve", "--headless", "--name", name, "--no-rt", "--data-dir", str(tmp_path)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
    )  # fmt: skip
    try:
        wait_for(lambda: any(e["child"] == "recorder" and e["event"] == "started" for e in events(tmp_path)))
        wait_for(lambda: any(e["child"] == "api" and e["event"] == "started" for e in events(tmp_path)))
        kinds = [(e["child"], e["event"]) for e in events(tmp_path)]
        assert kinds[:3] == [("control", "started"), ("recorder", "started"), ("api", "started")]  # in order

        # A dead reader is restarted.
        recorder = child_pid(tmp_path, "recorder")
        os.kill(recorder, signal.SIGKILL)
        wait_for(lambda: child_pid(tmp_path, "recorder") != recorder)

        # A dead control process is reported and restarted in the safe state.
        client = ControlClient(name)
        client.set_controller("pi-mbpi")
        client.set_setpoint(0.3)
        client.close()
        control = child_pid(tmp_path, "control")
        os.kill(control, signal.SIGKILL)
        restarted = wait_for(
            lambda: [e for e in events(tmp_path) if e["child"] == "control" and e["event"] == "restarted"]
        )
        assert any(e["child"] == "control" and e["event"] == "died" for e in events(tmp_path))
        assert restarted[-1]["safe_state"] is True and restarted[-1]["pid"] != control
        client = ControlClient(name)
        st = client.state()
        assert st["law"] == Law.OFF and client.latest()["dp_cmd_kgcm2"] == 0.0  # type: ignore[index]
        client.close()
    finally:
        sup.send_signal(signal.SIGTERM)
        assert sup.wait(60) == 0
    assert not shm.segment_path(name).exists()  # no segment left behind
    # Nor a lock file: the killed children's were taken over by their restarts (one name per segment and role).
    assert not list(locks.lock_dir().glob(f"segment-{name}.*"))
    assert not shm.segment_path(name).with_name(f".{name}.lock").exists()  # nor the mailbox's
    stopped = {e["child"] for e in events(tmp_path) if e["event"] == "stopped"}
    assert stopped == {"control", "recorder", "api"}
    for e in events(tmp_path):
        if e["event"] in ("started", "restarted"):
            with pytest.raises(ProcessLookupError):
                os.kill(int(e["pid"]), 0)


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs to keep one for the loop")
def test_readers_keep_off_the_loops_cpu(tmp_path: Path) -> None:
    """With real-time on, the loop has its CPU to itself: every other child keeps to the rest."""
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    env = {**os.environ, "SOFTARM_PORT": str(free_port())}
    allowed = set(os.sched_getaffinity(0))
    rt = max(allowed)
    sup = subprocess.Popen(
        [SOFTARM, "serve", "--headless", "--name", name, "--data-dir", str(tmp_path)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
    )  # fmt: skip
    try:
        wait_for(lambda: any(e["child"] == "api" and e["event"] == "started" for e in events(tmp_path)))
        control = child_pid(tmp_path, "control")
        wait_for(lambda: os.sched_getaffinity(control) == {rt})  # the loop pins itself once it starts
        for child in ("recorder", "api"):
            assert os.sched_getaffinity(child_pid(tmp_path, child)) == allowed - {rt}
        assert os.sched_getaffinity(sup.pid) == allowed - {rt}
        recorder = child_pid(tmp_path, "recorder")
        os.kill(recorder, signal.SIGKILL)  # a restarted reader keeps off it too
        wait_for(lambda: child_pid(tmp_path, "recorder") != recorder)
        assert os.sched_getaffinity(child_pid(tmp_path, "recorder")) == allowed - {rt}
    finally:
        sup.send_signal(signal.SIGTERM)
        assert sup.wait(60) == 0
