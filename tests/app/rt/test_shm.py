"""The shared-memory segment: layout, stale segments, torn-read-free ring, lost-sample counts."""

from __future__ import annotations

import multiprocessing as mp
import os
import subprocess
import time
import uuid

import numpy as np
import pytest

from app.channels import N_CHANNELS
from app.errors import UsageError
from app.rt import shm


@pytest.fixture
def name() -> str:
    n = f"softarm-test-{uuid.uuid4().hex[:8]}"
    yield n
    shm.segment_path(n).unlink(missing_ok=True)


def _sample(i: int) -> np.ndarray:
    """A sample whose every channel encodes its index: a torn row cannot pass for whole."""
    return i + np.arange(N_CHANNELS) * 1e-3


def test_segment_header_and_layout(name: str) -> None:
    w = shm.SegmentWriter(name, {"presets": ["off", "pid"]})
    r = shm.SegmentReader(name)
    assert bytes(r._mm[:8]) == shm.MAGIC
    assert r.info["schema_version"] == shm.SCHEMA_VERSION
    assert r.info["presets"] == ["off", "pid"]
    assert r.writer_pid == os.getpid()
    assert r.capacity >= 10 * 2000  # at least 10 s of 2 kHz samples
    assert r.latest() is None
    w.publish(_sample(0))
    w.beat(time.monotonic_ns())
    np.testing.assert_array_equal(r.latest(), _sample(0))
    assert r.heartbeat_age_s() < 1.0 and r.writer_alive()
    r.close()
    w.close()
    assert not shm.segment_path(name).exists()


def test_readers_never_unlink_the_segment(name: str) -> None:
    w = shm.SegmentWriter(name)
    for _ in range(3):
        shm.SegmentReader(name).close()
    assert shm.segment_path(name).exists()
    w.close()


def test_a_live_writer_is_running_to_another_process(name: str) -> None:
    w = shm.SegmentWriter(name)
    child = mp.get_context("spawn").Process(target=_report_running, args=(name,))
    child.start()
    child.join(30)
    assert child.exitcode == 3  # seen running (and beating) from another process
    w.close()


def _report_running(name: str) -> None:
    seg = shm.SegmentReader(name, writable=False)
    raise SystemExit(3 if seg.writer_running() and seg.writer_pid == os.getppid() else 4)


def test_a_killed_writer_whose_pid_another_process_has_is_not_running(name: str) -> None:
    """A pid is reused; (pid, start time) is not: the one writer-alive predicate tells them apart."""
    w = shm.SegmentWriter(name)
    w.beat(time.monotonic_ns())
    with subprocess.Popen(["sleep", "30"]) as other:
        try:
            seg = shm.SegmentReader(name)
            seg.header[shm.HeaderWord.PID] = other.pid  # as if the writer died and its pid went to `other`
            assert shm.pid_alive(other.pid) and seg.header[shm.HeaderWord.ALIVE] == 1
            assert not seg.writer_running() and not seg.writer_alive()
            seg.header[shm.HeaderWord.PID] = os.getpid()
            assert seg.writer_running() and seg.writer_alive()
            seg.close()
        finally:
            other.kill()
    w.close()


def test_a_stale_segment_is_detected_and_replaced(name: str) -> None:
    child = mp.get_context("spawn").Process(target=_die_without_closing, args=(name,))
    child.start()
    child.join(30)
    assert shm.segment_path(name).exists()  # the crashed writer left it behind
    old = shm.SegmentReader(name)
    assert not old.writer_alive()
    w = shm.SegmentWriter(name)
    assert old.replaced()
    fresh = shm.SegmentReader(name)
    assert fresh.writer_pid == os.getpid() and fresh.head == 0
    w.close()


def _die_without_closing(name: str) -> None:
    w = shm.SegmentWriter(name)
    w.publish(_sample(0))
    os._exit(0)  # as after kill -9: no close, no unlink


def _writer(name: str, n: int, ready: mp.Event) -> None:  # type: ignore[valid-type]
    w = shm.SegmentWriter(name)
    ready.set()  # type: ignore[attr-defined]
    for i in range(n):
        w.publish(_sample(i))
    w.beat(time.monotonic_ns())
    time.sleep(0.5)
    w.close(unlink=False)


def test_no_torn_read_while_the_writer_runs_at_full_rate(name: str) -> None:
    """A reader hammering the ring sees only whole samples, and counts every one it missed."""
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    n = 400_000  # several times the ring, as fast as the writer can go
    proc = ctx.Process(target=_writer, args=(name, n, ready))
    proc.start()
    assert ready.wait(30)
    time.sleep(0.05)
    r = shm.SegmentReader(name)
    r.next_index = 0
    received = 0
    lost = 0
    checked_rows = 0
    while True:
        rows, idx, n_lost = r.read_new()
        lost += n_lost
        received += idx.size
        if idx.size:
            expected = idx[:, None] + np.arange(N_CHANNELS)[None, :] * 1e-3
            np.testing.assert_array_equal(rows, expected)  # whole rows, right index
            assert np.all(np.diff(idx) > 0)
            checked_rows += idx.size
        if r.head >= n and r.next_index >= n:
            break
        if not proc.is_alive() and r.next_index >= r.head:
            break
    proc.join(30)
    assert received + lost == n  # every sample either arrived whole or was counted lost
    assert checked_rows > shm.CAPACITY  # the test saw real traffic
    r.close()
    shm.segment_path(name).unlink(missing_ok=True)


def test_a_reader_that_falls_behind_learns_how_many_it_lost(name: str) -> None:
    w = shm.SegmentWriter(name)
    r = shm.SegmentReader(name)
    for i in range(100):
        w.publish(_sample(i))
    rows, idx, lost = r.read_new()
    assert lost == 0 and list(idx) == list(range(100))
    extra = shm.CAPACITY + 500
    for i in range(100, 100 + extra):
        w.publish(_sample(i))
    rows, idx, lost = r.read_new()
    assert lost == 500 + 1  # skipped to the oldest sample still whole in the ring
    assert idx[0] == 100 + lost and idx[-1] == 100 + extra - 1
    np.testing.assert_array_equal(rows[-1], _sample(100 + extra - 1))
    assert r.lost == lost
    r.close()
    w.close()


def test_state_records_are_read_whole(name: str) -> None:
    w = shm.SegmentWriter(name)
    r = shm.SegmentReader(name)
    v = np.zeros(shm.N_STATE)
    v[shm.ST["t_s"]] = 1.5
    v[shm.ST["fault"]] = 4.0
    w.write_record(w.state, v)
    st = r.read_state()
    assert st["t_s"] == 1.5 and st["fault"] == 4.0 and st["seq"] % 2 == 0
    w.state[0] += 1.0  # a writer caught mid-write: readers wait, then give up loudly
    with pytest.raises(shm.SegmentError, match="changing"):
        r.read_state()
    r.close()
    w.close()


def test_a_missing_segment_is_a_clear_error(name: str) -> None:
    with pytest.raises(shm.SegmentError, match="no control process"):
        shm.SegmentReader(name)


# -- the section table ------------------------------------------------------------------------

SCHEMA_OFFSETS = {
    "state": 65536,
    "stats": 66176,
    "ring_seq": 66688,
    "ring": 328832,
    "mailbox": 4260992,
    "mailbox_text": 4523136,
    "acks": 4785280,
    "docs_head": 4789376,
    "docs": 4789440,
    "runs": 4814016,
    "runs_docs": 4815040,
    "gains": 4946112,
    "runs_gains": 4950720,
}


def test_the_binary_layout_is_the_schemas() -> None:
    """A change of the binary layout must come with a new SCHEMA_VERSION (and its offsets here)."""
    assert shm.SCHEMA_VERSION == 7
    layout = shm.Layout.build()
    assert layout.offsets == SCHEMA_OFFSETS and layout.size == 4956160


def test_the_header_describes_every_section_and_code(name: str) -> None:
    w = shm.SegmentWriter(name, {"presets": ["off"]})
    r = shm.SegmentReader(name)
    sections = r.info["sections"]
    assert set(sections) == {s.key for s in shm.Sections.sections()}
    assert sections["ring_data"]["shape"] == [shm.CAPACITY, N_CHANNELS]  # the names existing readers know
    assert sections["ring_seq"]["length"] == shm.CAPACITY
    assert sections["header"]["fields"]["cmd_tail"] == shm.HeaderWord.CMD_TAIL
    assert sections["mailbox"]["fields"] == {"seq": 0, "kind": 1, "arg0": 2, "joint": 9, "payload": 10}
    assert sections["runs"]["fields"]["status"] == shm.RunWord.STATUS
    assert sections["acks"]["fields"]["status"] == shm.AckWord.STATUS
    assert sections["state"]["fields"] == list(shm.STATE_FIELDS)
    assert r.info["codes"]["plan_status"] == {"0": "idle", "1": "running", "2": "completed", "3": "aborted"}
    assert r.info["codes"]["run_kind"] == {"1": "plan", "2": "free"}
    assert r.info["codes"]["ack_status"] == {"1": "applied", "2": "refused"}
    for sec in shm.Sections.sections():  # every view has its declared shape and type
        view = getattr(r, sec.name)
        assert view.dtype == sec.dtype and view.shape == sec.resolve(r.layout.sizes)
    r.close()
    w.close()


def test_rows_and_records_fit_their_sections() -> None:
    from app.control.layout import N_GAINS

    assert N_GAINS <= shm.N_GAIN_WORDS
    assert len(shm.STATE_FIELDS) <= shm.N_STATE and len(shm.STATS_FIELDS) <= shm.N_STATS
    assert len(shm.JOINT_STATE_FIELDS) <= shm.N_JOINT_STATE
    for sec in shm.Sections.sections():
        if isinstance(sec.fields, type):
            assert max(sec.fields) < sec.resolve(shm.dims(shm.CAPACITY, 1))[-1], sec.name


def test_a_section_is_one_declaration(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Declared once on the table, a section is placed, described, viewed by writer and reader, and dropped."""
    extra_section = shm.Section(np.float64, (4, 8), note="a test section")
    extra_section.__set_name__(shm.Sections, "estimator")
    monkeypatch.setattr(shm.Sections, "estimator", extra_section, raising=False)
    layout = shm.Layout.build()
    assert layout.offsets["estimator"] >= SCHEMA_OFFSETS["gains"]  # placed after every existing one
    w = shm.SegmentWriter(name)
    r = shm.SegmentReader(name)
    w.estimator[2, 3] = 1.5  # type: ignore[attr-defined]
    assert r.estimator.shape == (4, 8) and r.estimator[2, 3] == 1.5  # type: ignore[attr-defined]
    assert r.info["sections"]["estimator"]["rows"] == "a test section"
    r.close()
    with pytest.raises(shm.SegmentError, match="estimator: the segment is closed"):
        r.estimator  # type: ignore[attr-defined]  # noqa: B018
    w.close()


def test_a_segment_without_a_known_section_is_refused(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    w = shm.SegmentWriter(name)
    extra_section = shm.Section(np.float64, (4,))
    extra_section.__set_name__(shm.Sections, "calibration")
    monkeypatch.setattr(shm.Sections, "calibration", extra_section, raising=False)
    with pytest.raises(shm.SegmentError, match="section calibration: missing"):
        shm.SegmentReader(name)  # newer code than the writer's: one clear line, not a KeyError
    monkeypatch.undo()
    w.close()


def test_closed_views_say_so(name: str) -> None:
    w = shm.SegmentWriter(name)
    r = shm.SegmentReader(name)
    r.close()
    with pytest.raises(shm.SegmentError, match="ring: the segment is closed"):
        r.ring  # noqa: B018
    w.close()
    with pytest.raises(shm.SegmentError, match="header: the segment is closed"):
        w.header  # noqa: B018


def test_runs_table_rows_read_by_their_enums(name: str) -> None:
    w = shm.SegmentWriter(name)
    r = shm.SegmentReader(name)
    assert r.read_run(0) is None  # an empty row is no run
    gains = np.arange(shm.N_GAIN_WORDS, dtype=np.float64)
    w.begin_run(1, shm.RunKind.FREE, 5, np.frombuffer(b"doc", dtype=np.uint8), 3, gains)
    run = r.read_run(1)
    assert run is not None and np.array_equal(run.pop("gains"), gains)  # the loop's vector, as it ran
    assert run == {"seq": 1, "kind": "free", "start": 5, "end": -1, "status": "running", "doc": "doc", "controller": 3,
                   "joint": 0}  # fmt: skip
    w.end_run(1, 9, shm.RunStatus.ABORTED)
    run = r.read_run(1)
    assert run is not None and run["end"] == 9 and run["status"] == "aborted"
    assert r.runs[1, shm.RunWord.STATUS] == shm.RunStatus.ABORTED
    r.close()
    w.close()


def test_a_reader_cannot_hide_a_section() -> None:
    with pytest.raises(TypeError, match="ring: the name of a segment section"):

        class Shadowing(shm.SegmentReader):
            @property
            def ring(self) -> np.ndarray:  # type: ignore[override]
                return np.zeros(1)


@pytest.mark.parametrize("bad", ["", ".", "..", "../x", "a/b", ".softarm-locks", ".hidden", "x" * 101, "a b", "é"])
def test_no_segment_name_reaches_beside_the_segments(bad: str) -> None:
    """One rule for every name, in segment_path: a reader, a writer, a client's mailbox lock all refuse it."""
    for use in (shm.segment_path, shm.SegmentReader, shm.SegmentWriter, shm.MailboxLock):
        with pytest.raises(UsageError, match=r"^name: a plain file name"):
            use(bad)


def test_a_clean_close_leaves_nothing_in_dev_shm(name: str) -> None:
    w = shm.SegmentWriter(name)
    with shm.MailboxLock(name):  # a client sent a command: its lock file exists
        pass
    lock_file = shm.SHM_DIR / f".{name}.lock"
    assert lock_file.exists()
    w.close()
    assert not shm.segment_path(name).exists() and not lock_file.exists()
