"""The split of CPUs between the real-time loop and everything else."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading
import time

import pytest

from drivers.realtime import housekeeping_cpus, logs_off_the_clock, pin, rt_cpu


def test_the_loop_takes_the_highest_cpu_and_the_rest_keep_off_it() -> None:
    assert rt_cpu({0, 1}) == 1
    assert housekeeping_cpus({0, 1}) == {0}
    assert rt_cpu({0, 2, 5}) == 5 and housekeeping_cpus({0, 2, 5}) == {0, 2}


def test_one_cpu_is_shared_rather_than_left_empty() -> None:
    assert housekeeping_cpus({3}) == {3}


def test_pin_refuses_without_raising() -> None:
    assert pin(2**22 + 12345, {0}) is False  # no such process
    assert pin(os.getpid(), set(os.sched_getaffinity(0))) is True


CHILD_POLICY = """
import os, subprocess, sys
from drivers.realtime import setup_realtime
rt = setup_realtime()
child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(5)"])
print(rt.fifo, os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO,
      os.sched_getscheduler(child.pid) == os.SCHED_OTHER, flush=True)
child.kill()
"""


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root (or CAP_SYS_NICE)")
def test_what_a_real_time_process_starts_runs_at_a_normal_priority() -> None:
    """The priority is the process's alone (SCHED_RESET_ON_FORK): readers a bench starts after its
    real-time set-up ran at SCHED_FIFO on the loop's CPU, 20 of them, and the loop overran a tick in 4."""
    out = subprocess.run([sys.executable, "-c", CHILD_POLICY], capture_output=True, text=True, timeout=60)
    assert out.stdout.split() == ["True", "True", "True"], out.stderr


class _SlowFile(logging.Handler):
    """A log file whose write blocks until released (a disk throttling its writers), saying which
    thread wrote each record."""

    def __init__(self) -> None:
        super().__init__()
        self.unblock = threading.Event()
        self.written: list[tuple[str, int]] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.unblock.wait(10)
        self.written.append((record.getMessage(), threading.get_ident()))


def test_a_clocks_log_line_is_written_by_another_thread_and_none_is_lost() -> None:
    """A warning from a clock's thread returns at once while its write blocks (measured on the device:
    a write held its next commands 3.9 ms); every record is written, in order, by the time it leaves,
    and the process's handlers are back as they were."""
    root, slow = logging.getLogger(), _SlowFile()
    before = root.handlers[:]
    root.addHandler(slow)
    log = logging.getLogger("test.clock")
    try:
        with logs_off_the_clock():
            t0 = time.perf_counter()
            for k in range(3):
                log.warning("late command %d", k)
            assert time.perf_counter() - t0 < 1.0 and slow.written == []  # queued, not waiting for the write
            slow.unblock.set()
        assert [m for m, _ in slow.written] == ["late command 0", "late command 1", "late command 2"]
        assert {tid for _, tid in slow.written} != {threading.get_ident()}
        assert root.handlers == [*before, slow]
    finally:
        root.removeHandler(slow)


DIES_WITH_A_QUEUED_LINE = """
import logging, os, sys
from drivers.realtime import flush_logs, logs_off_the_clock
logging.basicConfig(stream=sys.stdout, format="%(message)s")
with logs_off_the_clock():
    logging.getLogger("device").error("dying on schedule")
    flush_logs()
    os._exit(3)
"""


def test_a_process_that_exits_at_once_writes_what_it_queued_first() -> None:
    """The emulator's scheduled death (os._exit, no clean-up) still leaves its last line in its log."""
    out = subprocess.run([sys.executable, "-c", DIES_WITH_A_QUEUED_LINE], capture_output=True, text=True, timeout=60)
    assert out.returncode == 3 and out.stdout == "dying on schedule\n", (out.stdout, out.stderr)
