"""The split of CPUs between the real-time loop and everything else."""

from __future__ import annotations

import os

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
