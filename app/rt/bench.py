"""`softarm bench loop`: the real-time loop's timing with readers hammering its ring.

Runs the loop in this process with its real-time settings for S seconds, with N reader
processes polling the ring at 1 kHz, and reports lateness, overruns, missed outer ticks and
the shared-memory publish time (and the round trip with the testbed driver).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
import uuid
from typing import Any

import numpy as np

from app.rt import shm
from app.rt.control_main import make_driver
from app.rt.locks import rig_of
from app.rt.loop import ControlLoop
from app.rt.timing import summary_us


def _reader(name: str, rate_hz: float, stop: Any, out: Any) -> None:
    """Poll the ring like a telemetry client: read what is new, count samples and losses."""
    seg = shm.SegmentReader(name)
    period = 1.0 / rate_hz
    n = lost = 0
    nxt = time.monotonic()
    while not stop.is_set():
        rows, _, n_lost = seg.read_new()
        n += rows.shape[0]
        lost += n_lost
        nxt += period
        delay = nxt - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    out.put((n, lost))
    seg.close()


def bare_loop(seconds: float, period_ns: int = 500_000, margin_ns: int = 400_000) -> dict[str, float]:
    """The loop's own wait (compiled, the same code) with no work per tick: what the OS gives any loop here."""
    from app.rt.fastloop import bare_ticks
    from app.rt.timing import new_histogram

    h = new_histogram()
    bare_ticks(0, period_ns, margin_ns, h)  # compiled (or loaded) before the timed ticks
    bare_ticks(round(seconds * 1e9 / period_ns), period_ns, margin_ns, h)
    return summary_us(h)


def _bare_child(seconds: float, out: Any) -> None:
    from app.rt.loop import setup_realtime

    setup_realtime()
    out.put(bare_loop(seconds))


def bare_baseline(seconds: float = 10.0) -> dict[str, float]:
    """The bare loop in a process of its own with the loop's real-time settings (its CPU, SCHED_FIFO):
    the machine's tail, for a bench whose loop runs in another process (`softarm bench api`)."""
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    proc = ctx.Process(target=_bare_child, args=(seconds, out), daemon=True)
    proc.start()
    result: dict[str, float] = out.get(timeout=seconds + 60)
    proc.join(10)
    return result


def bench_loop(
    seconds: float = 60.0,
    readers: int = 0,
    driver: str = "sim",
    testbed_addr: str | None = None,
    controller: str = "pi-mbpi",
    moving: bool = False,
) -> dict[str, Any]:
    """Run the loop and return the figures `--json` prints; `moving`: the joint follows the paper's
    sine (b) throughout the timed run (an adaptive law estimates only while the joint moves)."""
    name = f"softarm-bench-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    hw = make_driver(driver, testbed_addr)
    loop = ControlLoop(hw, name=name, controller=controller, rig=rig_of(driver, testbed_addr))  # one loop per rig
    loop.open()
    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    results = ctx.Queue()
    procs = [ctx.Process(target=_reader, args=(name, 1000.0, stop, results), daemon=True) for _ in range(readers)]
    for p in procs:
        p.start()
    # Readers importing numpy and mapping the segment first: the loop idles meanwhile.
    loop.run(duration_s=min(2.0, seconds), realtime=True)
    loop.end_startup()  # the bench's own warm-up is the start-up: the timed run's figures start afresh
    bare = bare_loop(min(10.0, seconds / 4))  # same process, same real-time settings
    if moving:  # queued now, taken by the loop's first tick
        from app.experiments.plans import MAX_DURATION_S, SinePlan
        from app.rt.client import ControlClient

        client = ControlClient(name)
        client.send(*client.plan_command(SinePlan(duration_s=min(seconds + 1.0, MAX_DURATION_S)), controller))
        client.close()
    ticks0 = loop.ticks
    loop.run(duration_s=seconds, realtime=True)
    stop.set()
    reads = [results.get(timeout=30) for _ in procs]
    for p in procs:
        p.join(10)
    late, pub = summary_us(loop.hist_late), summary_us(loop.hist_publish)
    out: dict[str, Any] = {
        "lateness_us": late,
        "bare_loop_lateness_us": bare,
        "compute_us": summary_us(loop.hist_compute),
        "overruns": loop.overruns,
        "ticks": loop.ticks - ticks0,
        "missed_outer": loop.missed_outer,
        "publish_us": {"p50": pub["p50"], "p99": pub["p99"]},
        "readers": readers,
        "reader_samples": [n for n, _ in reads],
        "reader_lost": [lost for _, lost in reads],
        "realtime": {"fifo": loop.rt.fifo, "affinity": loop.rt.affinity, "mlock": loop.rt.mlock},
        "driver": driver,
        "controller": controller,
        "moving": moving,
        "plans_run": loop.plan_seq,
    }
    round_trips = loop.caps.round_trips
    if round_trips is not None:
        rt = np.asarray(round_trips.round_trips_s()) * 1e6
        if rt.size:
            p50, p99 = np.percentile(rt, [50, 99])
            out["roundtrip_us"] = {"p50": float(p50), "p99": float(p99), "max": float(rt.max())}
    loop.close()
    return out
