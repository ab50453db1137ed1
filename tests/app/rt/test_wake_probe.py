"""The benches' same-run baseline: a bare wake-up beside the loop or the device (app.rt.bench.WakeProbe)."""

from __future__ import annotations

import os
import time

import pytest

from app.rt.bench import CHUNK_TICKS, WakeProbe
from drivers.realtime import housekeeping_cpus


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root (or CAP_SYS_NICE)")
def test_a_probe_counts_only_the_timed_run_and_says_what_it_was_granted() -> None:
    """Its figures are the bench's timed run's, not its start-up's: begin() drops what came before
    (to within a chunk of 0.1 s: the compiled wait is told nothing in between)."""
    probe = WakeProbe(housekeeping_cpus(), 41, "test probe")
    started = time.monotonic()
    time.sleep(2.5)
    probe.begin()
    time.sleep(1.3)
    out = probe.stop()
    lived_ticks = (time.monotonic() - started) * 2000
    assert out["fifo"] == 1.0
    assert 0 < out["ticks"] < lived_ticks - 3000 and out["ticks"] % CHUNK_TICKS == 0, (out, lived_ticks)
    assert 0.0 <= out["p50"] <= out["p99"] <= out["p999"] <= out["max"]
    assert 0 <= out["late_over_period"] <= out["ticks"]
    assert probe.stop() == out  # once stopped, the same figures
