"""The loop's run bookkeeping on a real segment: a plan's and a recording's spans in the runs table."""

from __future__ import annotations

import subprocess
import sys
import uuid
from collections.abc import Iterator

import numpy as np
import pytest

from app.channels import N_CHANNELS
from app.rt import shm
from app.rt.runbook import RunBook

TEXT = np.frombuffer(b'{"plan": "step"}', dtype=np.uint8)
GAINS = np.arange(4.0)


@pytest.fixture
def writer() -> Iterator[shm.SegmentWriter]:
    w = shm.SegmentWriter(f"softarm-test-{uuid.uuid4().hex[:8]}")
    yield w
    w.close()


def _ticks(w: shm.SegmentWriter, n: int) -> None:
    for _ in range(n):
        w.publish(np.zeros(N_CHANNELS))


def test_a_completed_plan_ends_at_its_last_sample_and_publishes_its_span(writer: shm.SegmentWriter) -> None:
    book = RunBook()
    _ticks(writer, 3)
    book.start_plan(writer, TEXT, 2, GAINS)
    _ticks(writer, 10)
    book.end_plan(writer, shm.PlanStatus.COMPLETED, end_run=True)
    r = shm.SegmentReader(writer.name)
    run = r.read_run(book.plan_run)
    assert run is not None and (run["kind"], run["status"], run["start"], run["end"]) == ("plan", "completed", 3, 12)
    assert run["controller"] == 2 and shm.run_doc(run) == {"plan": "step"} and run["gains"][:4].tolist() == [0, 1, 2, 3]
    v = np.zeros(shm.N_STATE)
    book.publish(v)
    assert v[shm.ST["plan_seq"]] == 1 and v[shm.ST["plan_status"]] == shm.PlanStatus.COMPLETED
    assert (v[shm.ST["plan_start_index"]], v[shm.ST["plan_end_index"]], v[shm.ST["plan_run"]]) == (3, 12, 1)
    r.close()


def test_a_stop_ends_the_open_runs_as_aborted_after_its_ramp(writer: shm.SegmentWriter) -> None:
    book = RunBook()
    book.start_plan(writer, TEXT, 1, GAINS)
    book.record(writer, True, TEXT, 1, GAINS)
    book.record(writer, True, TEXT, 1, GAINS)  # again: still the one recording
    _ticks(writer, 5)
    book.end_plan(writer, shm.PlanStatus.ABORTED, end_run=False)  # left open: the stop's ramp is its end
    aborted = [book.plan_run, book.stop_recording()]
    assert aborted == [1, 2] and book.stop_recording() is None
    _ticks(writer, 4)  # the ramp
    book.end_aborted(writer, [run for run in aborted if run is not None])
    r = shm.SegmentReader(writer.name)
    for run in (1, 2):
        info = r.read_run(run)
        assert info is not None and info["status"] == "aborted" and info["end"] == 9
    assert book.plan_end_index == book.record_end_index == 9 and book.run_seq == 2
    r.close()


def test_readers_load_no_compiled_code() -> None:
    """The segment's readers (the API server, the recorder) never import numba, nor compiled modules."""
    code = (
        "import sys, app.rt.shm.reader, app.rt.shm;"
        "print(sorted(m for m in sys.modules if m == 'numba' or m.startswith('numba.')) or 'none')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "none"
