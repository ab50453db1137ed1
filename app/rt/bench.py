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

from app.channels import TICK_HZ
from app.errors import UsageError
from app.rt import shm
from app.rt.control_main import make_driver
from app.rt.fastloop import STARTUP_TICKS
from app.rt.locks import rig_of
from app.rt.loop import ControlLoop, DriverError
from app.rt.timing import summary_us
from drivers.realtime import housekeeping_cpus, pin


def _reader(name: str, rate_hz: float, ready: Any, stop: Any, out: Any) -> None:
    """Poll the ring like a telemetry client: read what is new, count samples and losses. Off the
    loop's CPU, as `softarm run` keeps its readers (the bench's process, whose CPU it is, started it)."""
    pin(os.getpid(), housekeeping_cpus())
    seg = shm.SegmentReader(name)
    ready.put(os.getpid())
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


STARTUP_S = STARTUP_TICKS / TICK_HZ  # the loop's start-up, published apart: the bench's timed run follows it


def bare_loop(seconds: float, period_ns: int = 500_000, margin_ns: int = 400_000) -> dict[str, float]:
    """The loop's own wait (compiled, the same code) with no work per tick: what the OS gives any loop here."""
    from app.rt.fastloop import bare_ticks
    from app.rt.timing import count_above, new_histogram

    h = new_histogram()
    bare_ticks(0, period_ns, margin_ns, h)  # compiled (or loaded) before the timed ticks
    n = round(seconds * 1e9 / period_ns)
    bare_ticks(n, period_ns, margin_ns, h)
    # ticks later than a period: what the loop would count as missed at an outer tick (1 in 10)
    return {**summary_us(h), "ticks": float(n), "late_over_period": count_above(h, period_ns)}


def _bare_child(seconds: float, out: Any) -> None:
    from drivers.realtime import setup_realtime, spin_us

    rt = setup_realtime()
    out.put(bare_loop(seconds, margin_ns=round(spin_us(rt) * 1e3)))  # the spin the loop would get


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
    sine (b) throughout the timed run (an adaptive law estimates only while the joint moves).

    One run, as `softarm control` runs: the loop's own start-up (its first 2 s, published apart)
    and then `seconds` of steady state, whose figures these are. The bare loop runs first, in
    this process with the same real-time settings, before the driver is brought up. On the
    testbed driver without an address the bench starts the emulator itself (at its real-time
    settings, as a lab's device keeps its 2 kHz) and reports what the device saw: the gaps
    between the loop's commands at its socket, its command timeouts, how late it took them.
    """
    from drivers.testbed.process import EmulatorProcess

    name = f"softarm-bench-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    device = EmulatorProcess() if driver == "testbed" and testbed_addr is None else None
    addr = device.addr if device is not None else testbed_addr
    ctx = mp.get_context("spawn")
    stop, ready, results = ctx.Event(), ctx.Queue(), ctx.Queue()
    procs = []
    try:
        hw = make_driver(driver, addr)
        loop = ControlLoop(hw, name=name, controller=controller, rig=rig_of(driver, addr))  # one loop per rig
        loop.open(realtime=True)
        try:
            # same process, same real-time settings and spin, no driver yet
            bare = bare_loop(min(10.0, seconds / 4), margin_ns=loop.margin_ns)
            procs = [ctx.Process(target=_reader, args=(name, 1000.0, ready, stop, results), daemon=True)
                     for _ in range(readers)]  # fmt: skip
            for p in procs:
                p.start()
            for _ in procs:  # each has imported numpy and mapped the segment before the loop starts
                ready.get(timeout=120)
            if moving:  # queued now, taken by the loop's first tick
                from app.experiments.plans import MAX_DURATION_S, SinePlan
                from app.rt.client import ControlClient

                client = ControlClient(name)
                duration_s = min(STARTUP_S + seconds + 1.0, MAX_DURATION_S)
                client.send(*client.plan_command(SinePlan(duration_s=duration_s), controller))
                client.close()
            loop.run(duration_s=STARTUP_S + seconds)
        finally:
            loop.close()  # whatever failed: the segment and the rig are released
    except DriverError as exc:
        raise UsageError(str(exc)) from None
    finally:
        stop.set()
        device_counters = device.stop() if device is not None else None
    reads = [results.get(timeout=30) for _ in procs]
    for p in procs:
        p.join(10)
    late, pub = summary_us(loop.hist_late), summary_us(loop.hist_publish)
    st = loop.stats_snapshot()
    out: dict[str, Any] = {
        "lateness_us": late,
        "bare_loop_lateness_us": bare,
        "compute_us": summary_us(loop.hist_compute),
        "overruns": loop.overruns,
        "ticks": loop.ticks - STARTUP_TICKS,
        "missed_outer": loop.missed_outer,
        "publish_us": {"p50": pub["p50"], "p99": pub["p99"]},
        "startup": {k: st[k] for k in shm.STARTUP_STATS if k != "steady"},
        "readers": readers,
        "reader_samples": [n for n, _ in reads],
        "reader_lost": [lost for _, lost in reads],
        "realtime": {"fifo": loop.rt.fifo, "affinity": loop.rt.affinity, "mlock": loop.rt.mlock},
        "spin_us": loop.margin_ns / 1e3,
        "driver": driver,
        "controller": controller,
        "moving": moving,
        "plans_run": loop.plan_seq,
        "trip": loop.fault_name(),
    }
    if loop.caps.compiled_link is not None:  # steady state's round trips, by the kernel's receive stamps
        out["roundtrip_us"] = {"count": int(loop.hist_rtt[0]), **summary_us(loop.hist_rtt)}
    if driver == "testbed":
        out["device"] = device_figures(device_counters)
    return out


def device_figures(counters: dict[str, Any] | None) -> dict[str, Any]:
    """What the emulated device saw (None: a device of the lab's, which does not say)."""
    if counters is None:
        return {"emulated": False}
    keys = ("commands", "cmd_gap_max_ms", "cmd_gaps_5ms", "cmd_gaps_20ms", "cmd_gaps_50ms", "cmd_timeouts",
            "service_late_max_ms", "service_late_5ms", "sessions")  # fmt: skip
    return {"emulated": True, **{k: counters[k] for k in keys}}
