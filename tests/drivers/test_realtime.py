"""The split of CPUs between the real-time loop and everything else."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from drivers.realtime import housekeeping_cpus, pin, rt_cpu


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
