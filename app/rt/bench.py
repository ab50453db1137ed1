"""`softarm bench loop`: the real-time loop's timing with readers hammering its ring.

Runs the loop in this process with its real-time settings for S seconds, with N reader
processes polling the ring at 1 kHz, and reports lateness, overruns, missed outer ticks and
the shared-memory publish time (and the round trip with the testbed driver).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import time
import uuid
from typing import TYPE_CHECKING, Any

from app.channels import TICK_HZ
from app.errors import UsageError
from app.rt import shm
from app.rt.control_main import make_driver
from app.rt.fastloop import STARTUP_TICKS
from app.rt.joints import JointSpec
from app.rt.locks import rig_of
from app.rt.loop import ControlLoop, DriverError
from app.rt.timing import summary_us
from drivers.realtime import DEVICE_PRIORITY, LOOP_PRIORITY, housekeeping_cpus, pin, rt_cpu, setup_realtime, spin_us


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


if TYPE_CHECKING:
    from app.rigs.model import Rig
    from drivers.protocol import Hardware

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


def bare_baseline(seconds: float = 10.0) -> dict[str, float]:
    """The bare loop in a process of its own with the loop's real-time settings (its CPU, SCHED_FIFO,
    the spin it would get): the machine's tail, for a bench whose loop runs in another process
    (`softarm bench api`), measured before it starts."""
    probe = WakeProbe({rt_cpu()}, LOOP_PRIORITY, "bare loop", spin=True)
    probe.begin()
    time.sleep(seconds)
    return probe.stop()


PERIOD_NS = 500_000
"""The probes' period: the loop's tick (2 kHz), as the device's."""
CHUNK_TICKS = 200
"""Ticks between two looks at begin and stop: its figures' window is the bench's to within 0.1 s."""


def _probe_child(cpus: set[int], priority: int, who: str, spin: bool, ready: Any, begin_at: Any, stop: Any,
                 out: Any) -> None:  # fmt: skip
    from app.rt.fastloop import bare_ticks
    from app.rt.timing import count_above, new_histogram

    rt = setup_realtime(priority, cpus, who=who)
    margin_ns = round(spin_us(rt) * 1e3) if spin else 0
    h = new_histogram()
    bare_ticks(0, PERIOD_NS, margin_ns, h)  # compiled (or loaded) before the timed ticks
    ready.put(os.getpid())
    n, begun = 0, False
    while not stop.is_set():  # a tenth of a second at a time: the compiled wait cannot be told to stop
        if not begun and 0.0 < begin_at.value <= time.monotonic():
            h[:], n, begun = 0.0, 0, True  # the timed run begins: what came before is not its baseline
        bare_ticks(CHUNK_TICKS, PERIOD_NS, margin_ns, h)
        n += CHUNK_TICKS
    out.put({**summary_us(h), "ticks": float(n), "late_over_period": count_above(h, PERIOD_NS),
             "fifo": float(rt.fifo)})  # fmt: skip


class WakeProbe:
    """A bare 2 kHz wake-up (a sleep to each deadline, no work) on `cpus`, at a SCHED_FIFO priority
    one above the process it stands beside, for as long as a bench runs: what the OS gave any
    task there in the same run, the baseline the figures of the loop (its missed outer ticks) and of
    the device (how late it took a command, the round trip's tail) are judged against. Above them,
    so their own work never delays it; each wake-up costs them a few µs of their 500. `spin`: the
    loop's own wait instead (the spin the loop gets for the priority granted): the bare loop."""

    def __init__(self, cpus: set[int], priority: int, who: str, spin: bool = False) -> None:
        ctx = mp.get_context("spawn")
        self._stop, ready, self._out = ctx.Event(), ctx.Queue(), ctx.Queue()
        self._begin_at = ctx.Value("d", 0.0)  # CLOCK_MONOTONIC s, the same in every process; 0: not yet
        args = (cpus, priority, who, spin, ready, self._begin_at, self._stop, self._out)
        self._proc = ctx.Process(target=_probe_child, args=args, daemon=True)
        self._proc.start()
        self.result: dict[str, float] | None = None
        try:
            ready.get(timeout=120)
        except BaseException:  # never left behind at SCHED_FIFO
            self._proc.kill()
            raise

    def begin(self, after_s: float = 0.0) -> None:
        """Count only what follows `after_s` from now (the bench's timed run; to within 0.1 s)."""
        self._begin_at.value = time.monotonic() + after_s

    def stop(self) -> dict[str, float]:
        """Its lateness (p50, p99, p999, max µs), ticks and ticks over a period late, once stopped
        (again: the same)."""
        if self.result is None:
            self._stop.set()
            try:
                self.result = dict(self._out.get(timeout=30))
            finally:
                self._proc.join(10)
                if self._proc.is_alive():
                    self._proc.kill()
        return self.result


def device_probe() -> WakeProbe:
    """On the device's CPUs (the housekeeping ones), above the emulator."""
    return WakeProbe(housekeeping_cpus(), DEVICE_PRIORITY + 1, "device probe")


def loop_probe(cpu: int | None = None) -> WakeProbe:
    """On the loop's CPU (`cpu`: known before the loop pinned this process to it), above the loop."""
    return WakeProbe({rt_cpu() if cpu is None else cpu}, LOOP_PRIORITY + 1, "loop probe")


def rig_of_n(rig: Rig, n_joints: int | None) -> Rig:
    """The rig as given, or (`n_joints`) a rig of that many copies of its first joint, each its own
    noise: how the loop's cost per joint is measured before a rig of that size exists."""
    if n_joints is None:
        return rig
    first = rig.joints[0]
    copies = [first.model_copy(update={"name": f"j{i + 1}", "noise_stream": i, "channel": None})
              for i in range(n_joints)]  # fmt: skip
    return rig.model_copy(update={"name": f"{rig.name}-x{n_joints}", "joints": copies})


def joint_specs(rig: Rig, driver: str, addr: str | None, seed: int = 0) -> list[JointSpec]:
    """A driver per joint of the rig, each on its plant and noise stream, the controller on its model."""
    return [JointSpec(j.name, make_driver(driver, addr, seed, plant=j.plant, stream=k), j.controller_model(),
                      j.calibration, j.angle_limit_rad)
            for j, k in zip(rig.joints, rig.noise_streams(), strict=True)]  # fmt: skip


def bench_loop(
    seconds: float = 60.0,
    readers: int = 0,
    driver: str = "sim",
    testbed_addr: str | None = None,
    controller: str = "pi-mbpi",
    moving: bool = False,
    rig: Rig | None = None,
) -> dict[str, Any]:
    """Run the loop and return the figures `--json` prints; `moving`: the (first) joint follows the
    paper's sine (b) throughout the timed run (an adaptive law estimates only while the joint moves),
    the others holding. `rig`: every joint of it (None: the paper's one joint, as `softarm control`).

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
    probe: WakeProbe | None = None  # beside the device
    beside: WakeProbe | None = None  # beside the loop
    addr = device.addr if device is not None else testbed_addr
    ctx = mp.get_context("spawn")
    stop, ready, results = ctx.Event(), ctx.Queue(), ctx.Queue()
    procs = []
    try:
        if device is not None:  # on the device's CPUs, known before the loop takes its own
            probe = device_probe()
        loop_cpu = rt_cpu()
        hw: Hardware | list[JointSpec] = make_driver(driver, addr) if rig is None else joint_specs(rig, driver, addr)
        loop = ControlLoop(hw, name=name, controller=controller, rig=rig_of(driver, addr))  # one loop per rig
        loop.open(realtime=True)
        try:
            # same process, same real-time settings and spin, no driver yet
            bare = bare_loop(min(10.0, seconds / 4), margin_ns=loop.margin_ns)
            beside = loop_probe(loop_cpu)  # after the bare loop: that baseline runs beside nothing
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
            for wake in (probe, beside):
                if wake is not None:
                    wake.begin(after_s=STARTUP_S)  # the loop's steady state, as its figures
            loop.run(duration_s=STARTUP_S + seconds)
            for wake in (probe, beside):  # the timed run's window, not the stop's ramp
                if wake is not None:
                    wake.stop()
        finally:
            loop.close()  # whatever failed: the segment and the rig are released
    except DriverError as exc:
        raise UsageError(str(exc)) from None
    finally:
        stop.set()
        with contextlib.ExitStack() as ends:  # each stopped, whichever raises
            ends.callback(lambda: beside.stop() if beside is not None else None)
            ends.callback(lambda: probe.stop() if probe is not None else None)
            device_counters = device.stop() if device is not None else None
        probe_figures = probe.result if probe is not None else None
        beside_figures = beside.result if beside is not None else None
    reads = [results.get(timeout=30) for _ in procs]
    for p in procs:
        p.join(10)
    late, pub = summary_us(loop.hist_late), summary_us(loop.hist_publish)
    st = loop.stats_snapshot()
    out: dict[str, Any] = {
        "lateness_us": late,
        "bare_loop_lateness_us": bare,
        "loop_probe_us": beside_figures,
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
        "rig": rig.name if rig is not None else None,
        "joints": len(loop.joints),
        "controller": controller,
        "moving": moving,
        "plans_run": loop.runs.plan_seq,
        "trip": loop.fault_name(),
    }
    if loop.caps.compiled_link is not None:  # steady state's round trips, by the kernel's receive stamps
        out["roundtrip_us"] = {"count": int(loop.hist_rtt[0]), **summary_us(loop.hist_rtt)}
    if driver == "testbed":
        out["device"] = device_figures(device_counters, probe_figures)
    return out


def device_figures(counters: dict[str, Any] | None, probe: dict[str, float] | None = None) -> dict[str, Any]:
    """What the emulated device saw (None: a device of the lab's, which does not say), and the bare
    wake-up's lateness beside it on its CPUs (`device_probe`) as `probe_us`."""
    if counters is None:
        return {"emulated": False}
    keys = ("commands", "cmd_gap_max_ms", "cmd_gaps_5ms", "cmd_gaps_20ms", "cmd_gaps_50ms", "cmd_timeouts",
            "service_late_max_ms", "service_late_5ms", "sessions")  # fmt: skip
    return {"emulated": True, **{k: counters[k] for k in keys}, **({"probe_us": probe} if probe else {})}
