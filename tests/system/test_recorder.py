"""The recorder as a real process: live runs land in run files, even when processes die."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from app.channels import N_CHANNELS
from app.experiments.catalog import Catalog
from app.experiments.plans import SinePlan, StepPlan
from app.experiments.runfile import read_run
from app.rt import shm
from app.rt.client import ControlClient
from app.rt.recorder import Recorder
from backend.cli import main as cli_main
from tests.system.procs import SOFTARM, go, spare_recorder, start_control, start_recorder, stop, wait_for

pytestmark = pytest.mark.system


@dataclass
class Stack:
    """A control process, its recorder (which a test may kill and replace) and a client."""

    client: ControlClient
    control: subprocess.Popen[bytes]
    recorder: subprocess.Popen[bytes]
    data_dir: Path


def _stack(data_dir: Path, *control_args: str) -> Iterator[Stack]:
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    control = start_control(name, *control_args)
    st = Stack(ControlClient(name), control, start_recorder(name, data_dir), data_dir)
    assert st.client.record(True, run_id="ready").applied  # a first run shows the recorder is attached
    assert st.client.record(False).applied
    finished(data_dir, "ready")
    yield st
    st.client.close()
    stop(st.recorder)
    stop(control)
    shm.segment_path(name).unlink(missing_ok=True)


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """One stack for the tests that leave the control process running."""
    yield from _stack(tmp_path_factory.mktemp("recorder"))


@pytest.fixture
def own_stack(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Stack]:
    """A stack of its own (control options: the parameter), for a test that kills its control process."""
    yield from _stack(tmp_path, *getattr(request, "param", ()))


def finished(data_dir: Path, run_id: str, status: str = "completed"):  # type: ignore[no-untyped-def]
    """The catalog entry once the run has that status and the recorder is done with it: it writes
    the run file, then the catalog's row, then removes the journal (a crash in between leaves a
    journal that recovery finishes again), so the row alone is not yet the end of its work."""

    def done():  # type: ignore[no-untyped-def]
        entry = Catalog(data_dir).get(run_id)
        journal = data_dir / "runs" / f"{run_id}.journal"
        return entry if entry is not None and entry.status == status and not journal.exists() else None

    return wait_for(done)


def test_a_live_plan_becomes_a_run_file_with_metrics(stack: Stack) -> None:
    client, tmp_path = stack.client, stack.data_dir
    assert client.start_plan(StepPlan(steps=[(0.2, 0.3)], duration_s=1.5), "pi-mbpi", run_id="live-step").applied
    meta, ch = read_run(finished(tmp_path, "live-step").path)
    assert meta.plan_kind == "step" and meta.controller == "pi-mbpi" and meta.gains["Kp_pos"] == 12.0
    assert meta.plant["driver"] == "sim" and meta.plant["T_C"] == 0.17
    assert ch["t_s"].size == 3000 and ch["t_s"][0] == 0.0
    assert ch["reference_rad"][-1] == 0.3
    assert meta.metrics["rise_time_s"] is not None and meta.metrics["overshoot_pct"] < 10.0
    # Free recording too, with the controller and gains the loop ran (pid retuned live, not its preset).
    assert client.set_gains("pid", {"Kp": 0.6}).applied
    assert client.set_controller("pid").applied
    assert client.record(True, run_id="free-1").applied
    time.sleep(0.5)
    assert client.record(False).applied
    meta, ch = read_run(finished(tmp_path, "free-1").path)
    assert 800 < ch["t_s"].size < 1400
    assert meta.controller == "pid" and meta.gains["Kp"] == 0.6 and meta.gains["Ki"] == 7.0
    # A plan records the gains the loop ran: the live retune plus the request's overrides.
    assert client.start_plan(
        StepPlan(steps=[(0.0, 0.1)], duration_s=0.05), "pid", {"Ki": 5.0}, run_id="pid-ran"
    ).applied
    meta, _ = read_run(finished(tmp_path, "pid-ran").path)
    assert meta.controller == "pid" and meta.gains["Kp"] == 0.6 and meta.gains["Ki"] == 5.0
    assert client.set_controller("off").applied


def test_short_plans_back_to_back_are_all_recorded(stack: Stack) -> None:
    """More runs than the recorder polls: the runs table keeps each one."""
    client, tmp_path = stack.client, stack.data_dir
    for k in range(5):
        client.start_plan(StepPlan(steps=[(0.0, 0.05 * k)], duration_s=0.02), "pid-zn", run_id=f"short-{k}")
        wait_for(lambda: client.state()["plan_active"] == 0.0)
    for k in range(5):
        finished(tmp_path, f"short-{k}")


def _journaled(data_dir: Path, run_id: str) -> int:
    path = data_dir / "runs" / f"{run_id}.journal"
    return path.stat().st_size // (8 * N_CHANNELS) if path.exists() else 0


def test_a_killed_recorder_resumes_the_run_from_the_ring_and_loses_nothing(stack: Stack) -> None:
    client, tmp_path = stack.client, stack.data_dir
    spare = spare_recorder(client.name, tmp_path)  # the restart, ready to go (the ring holds 16 s only)
    plan = SinePlan(duration_s=6.0)
    assert client.start_plan(plan, "pi-mbpi", run_id="orphan").applied
    wait_for(lambda: _journaled(tmp_path, "orphan") > 2000)
    os.kill(stack.recorder.pid, signal.SIGKILL)
    stack.recorder.wait(10)
    stack.recorder = spare
    assert Catalog(tmp_path).get("orphan").status == "running"  # type: ignore[union-attr]
    # Recorders of another segment sharing the data dir leave the run's journal alone.
    assert Recorder(f"softarm-test-other-{uuid.uuid4().hex[:6]}", tmp_path).recover() == []
    assert (tmp_path / "runs" / "orphan.journal").exists()
    go(spare)
    meta, ch = read_run(finished(tmp_path, "orphan").path)
    assert ch["t_s"].size == round(plan.duration_s * 2000) and meta.gaps == []  # every sample, once
    assert np.allclose(np.diff(ch["t_s"]), 0.0005)  # strictly increasing, no duplicate, no hole
    assert not (tmp_path / "runs" / "orphan.journal").exists()


def test_a_run_being_recorded_is_left_alone_by_other_recorders(stack: Stack) -> None:
    client, tmp_path = stack.client, stack.data_dir
    assert client.start_plan(SinePlan(duration_s=1.0), "pi-mbpi", run_id="busy").applied
    wait_for(lambda: _journaled(tmp_path, "busy") > 100)
    # A recorder following the same instance would resume the run from the ring; the journal's
    # flock (its live recorder holds it) is all that keeps it off.
    other = Recorder(client.name, tmp_path)
    other.seg = shm.SegmentReader(client.name, writable=False)
    try:
        assert other.recover() == [] and other.active == {}
    finally:
        other.seg.close()
    assert finished(tmp_path, "busy").duration_s == 1.0


def test_a_second_recorder_of_a_segment_is_refused_in_one_line(stack: Stack) -> None:
    """Two would fight over the loop's cursor (the first would lose samples as gaps)."""
    second = subprocess.run([SOFTARM, "record", "--name", stack.client.name, "--data-dir", str(stack.data_dir)],
                            capture_output=True, text=True, timeout=60)  # fmt: skip
    assert second.returncode == 2, second.stderr
    line = second.stderr.strip()
    assert "\n" not in line and f"--name {stack.client.name}: segment in use by" in line
    assert f"pid {stack.recorder.pid}" in line and "record" in line
    assert stack.recorder.poll() is None


def test_a_killed_control_process_leaves_its_run_on_disk_marked_aborted(own_stack: Stack, tmp_path: Path) -> None:
    client, control = own_stack.client, own_stack.control
    assert client.start_plan(SinePlan(duration_s=30.0), "pi-mbpi", run_id="doomed").applied
    start = int(client.state()["plan_start_index"])
    wait_for(lambda: _journaled(tmp_path, "doomed") > 2000)
    os.kill(control.pid, signal.SIGKILL)
    control.wait(10)
    head_at_death = client.seg.head
    _, ch = read_run(finished(tmp_path, "doomed", "aborted").path)
    assert ch["t_s"].size >= head_at_death - start - 200  # all but (at most) the last 100 ms
    assert ch["t_s"].size <= head_at_death - start
    assert np.all(np.diff(ch["t_s"]) > 0)


@pytest.mark.slow
@pytest.mark.parametrize("own_stack", [("--speed", "10")], indirect=True)
def test_a_recorder_down_longer_than_the_ring_leaves_a_marked_gap(
    own_stack: Stack, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    client = own_stack.client
    spare = spare_recorder(client.name, tmp_path)
    plan = SinePlan(duration_s=60.0)  # 6 s at 10 × real time: the ring (16.4 s) is overwritten meanwhile
    assert client.start_plan(plan, "pi-mbpi", run_id="gappy").applied
    start = int(client.state()["plan_start_index"])
    wait_for(lambda: _journaled(tmp_path, "gappy") > 1000)
    os.kill(own_stack.recorder.pid, signal.SIGKILL)
    own_stack.recorder.wait(10)
    own_stack.recorder = spare
    journaled = _journaled(tmp_path, "gappy")
    wait_for(lambda: client.seg.head > start + journaled + shm.CAPACITY + 2000, timeout_s=30.0)
    go(spare)
    entry = finished(tmp_path, "gappy")
    meta, ch = read_run(entry.path)
    assert meta.status == "completed" and len(meta.gaps) == 1
    gap = meta.gaps[0]
    assert gap.start_index == start + journaled and gap.samples > 2000
    assert ch["t_s"].size + gap.samples == round(plan.duration_s * 2000)
    t = ch["t_s"]
    assert np.allclose(np.diff(t[:journaled]), 0.0005) and np.allclose(np.diff(t[journaled:]), 0.0005)
    assert t[journaled] == pytest.approx(gap.t_s + gap.samples / 2000)  # t_s jumps over the gap
    assert entry.duration_s == plan.duration_s
    assert cli_main(["runs", "--data-dir", str(tmp_path), "show", "gappy", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["meta"]["gaps"] == [gap.model_dump()]  # `softarm runs show`
