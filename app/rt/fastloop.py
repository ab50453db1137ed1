"""The 2 kHz loop compiled: wait, driver I/O, tick, ring publish, state, statistics, in machine code.

`run_sim` runs tick after tick with no interpreter in between (the simulator's plant is compiled
code, so its read and write are too) and returns to Python only for what Python must do: a
command in the mailbox, a plan's event (its end, a trip during it, its load), a signal or the
supervisor's death (both seen from compiled code: the wake-up byte Python's C signal handler
writes, getppid) and, faster than real time, a recorder fallen behind. Idle, the loop never
enters the interpreter.
`run_link` is the same loop over the testbed's datagram link (drivers.testbed.link: send,
recvmsg with the kernel's stamps, the sequence and round-trip books, all compiled code).
Drivers whose I/O is Python (the mock, a subclass overriding read or write) run the same pieces
one call each per tick from `ControlLoop._run_python`: their read, `rt_tick`, their write,
`tick_end`, `tick_done` (the wait there is the interpreter's: see `ControlLoop._wait_interpreted`).
One implementation of the ring publish, the state and the statistics serves all three.

The loop's bookkeeping is one int64 vector (LI: tick count, deadlines, counters) and one float64
vector (LF), shared with Python by reference. A tick's compute is its own work, wake to the
end of its publication (the driver's I/O included); Python's work between two ticks (a command,
a plan's start) is published apart as the loop's service time, and both count towards an overrun.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from app.control.compiled import trip
from app.control.layout import C, Fault, Law
from app.experiments.program import Prog
from app.rt import shm
from app.rt.core import PL, rt_tick
from app.rt.shm.ring import (
    CMD_TAIL_WORD,
    HEAD_WORD,
    HEARTBEAT_NS_WORD,
    HEARTBEAT_WORD,
    RECORDER_NEXT_WORD,
    ring_publish,
    write_record,
)
from app.rt.timing import T_MAX, new_histogram, percentile, record, record_tick
from drivers.jit import jit
from drivers.native import monotonic_ns, orphaned, signalled, wait_until
from drivers.protocol import Status
from drivers.sim.plant import N_NOISE, advance, sense
from drivers.testbed.link import LK, Link, link_read, link_write

Vec = npt.NDArray[np.float64]
IVec = npt.NDArray[np.int64]

HEALTH_EVERY = 10
"""Ticks between heartbeats (200 Hz), and the ticks whose lateness counts as a missed outer tick:
the loop's own cadence, whatever `ratio` a cascade's gains give its outer PI."""
STATE_EVERY = 10  # ticks between state publications (200 Hz)
STATS_EVERY = 200  # ticks between statistics and the Python service (10 Hz)
STARTUP_TICKS = 4000  # the first 2 s of ticks are start-up: their figures are published apart
NEVER = 1 << 62  # a tick count no loop reaches
_DRIVER_FAULT = int(Fault.DRIVER)  # what a non-finite command on the simulated valves trips with
_ERROR = int(Status.ERROR)


class Ev(enum.IntFlag):
    """Why the compiled loop handed back to Python (flags: one return may carry several)."""

    COMMAND = 1  # the mailbox holds a command not yet done
    PLAN = 2  # the plan's time is up, it tripped, or its load is due
    STATS = 4  # 10 Hz: the statistics were published (Python's path refreshes its driver's counters)
    END = 8  # the requested number of ticks ran
    RECORDER = 16  # faster than real time: the recorder is more than half the ring behind
    SIGNAL = 32  # a signal arrived (Python's handler runs on return) or the supervisor is gone
    TRIP = 64  # at 10 Hz: a trip latched since the last look (Python describes it: app/rt/trips.py)


@enum.unique
class LI(enum.IntEnum):
    """The loop's int64 vector."""

    K = 0  # ticks run so far: the next tick's number
    K0 = 1  # the tick whose deadline is START_NS
    N_END = 2  # stop before this tick
    START_NS = 3  # deadline of tick K0, CLOCK_MONOTONIC ns
    PERIOD_NS = 4  # 0: as fast as it can (no deadlines)
    MARGIN_NS = 5  # spin this long before each deadline (sleep before that)
    PREV_WAKE = 6
    WAKE = 7  # the last tick's wake, ns
    LATE = 8  # the last tick's lateness, ns
    PERIOD_LAST = 9  # the last tick's wake minus the one before, ns
    PUBLISH = 10  # the last tick's ring publish, ns
    PENDING = 11  # 1: the last tick's compute and overrun are not recorded yet
    OVERRUNS = 12
    MISSED_OUTER = 13
    CMD_DONE = 14  # commands done (the mailbox holds more while CMD_TAIL is larger)
    STALE_CURSOR = 15  # a recorder cursor given up on (−2: none)
    NOISE_K = 16  # the simulator's next noise sample
    FASTER = 17  # 1: simulated time runs faster than real time (the recorder may be waited for)
    STEADY_AT = 18  # the tick at which start-up ends and the statistics start afresh
    STEADY = 19  # 1 once in steady state
    WAKE_FD = 20  # the signal wake-up pipe's read end (−1: none)
    PARENT_PID = 21  # the supervisor to stop with (0: none)
    TICK_END = 22  # when the last tick's own work ended, ns
    SERVICED = 23  # 1: Python ran after the last tick (its time counts as service, not compute)
    RTT_SEEN = 24  # the link's round trips recorded in the histogram so far (its RTT_COUNT then)
    TRIP_TOLD = 25  # 1 once the latched trip was handed to Python (Ev.TRIP); 0 while untripped
    TRIP_LINK_FAULT = 26  # the link's fault the trip latched on, + 1 (0: the trip was not the link's)
    PLAN_JOINT = 27  # the joint the plan's run is of (the plan drives the joints of Tick.column)
    TRIP_JOINT = 28  # the joint whose fault latched the rig's trip (−1: untripped)


N_LI = len(LI)

# The events as plain ints for compiled code (numba does not compile IntFlag members).
_EV_COMMAND, _EV_PLAN, _EV_STATS = int(Ev.COMMAND), int(Ev.PLAN), int(Ev.STATS)
_EV_END, _EV_RECORDER, _EV_SIGNAL = int(Ev.END), int(Ev.RECORDER), int(Ev.SIGNAL)
_EV_TRIP = int(Ev.TRIP)


@enum.unique
class LF(enum.IntEnum):
    """The loop's float64 vector."""

    DT = 0  # tick period of loop time, s
    LOAD_AT = 1  # plan time a pending load is due (inf: none)


N_LF = len(LF)

STATE_DYNAMIC: tuple[str, ...] = (
    "t_s",
    "law",
    "fault",
    "fault_t_s",
    "reference_rad",
    "torque_ref_nm",
    "plan_active",
    "plan_t_s",
    "plan_duration_s",
    "adapt_updates",
)
"""State fields the compiled code writes; Python writes the rest."""

STATS_COMPILED: tuple[str, ...] = (*shm.LOOP_STATS, *shm.STARTUP_STATS, *shm.SERVICE_STATS, *shm.LINK_STATS)
"""Statistics the compiled code writes; Python writes the rest."""

# Where those fields sit in their records: tuples of ints, frozen into the machine code.
_ST_AT = tuple(shm.ST[n] for n in STATE_DYNAMIC)
_ST_PLAN_JOINT, _ST_TRIP_JOINT = shm.ST["plan_joint"], shm.ST["trip_joint"]
JOINT_DYNAMIC: tuple[str, ...] = ("law", "fault", "fault_t_s", "reference_rad", "torque_ref_nm", "adapt_updates")
"""Each joint's state fields the compiled code writes (at N_STATE + j·N_JOINT_STATE)."""
_JST_AT = tuple(shm.JST[n] for n in JOINT_DYNAMIC)
_JS0, _JSW = shm.N_STATE, shm.N_JOINT_STATE
_LOOP_AT = tuple(shm.SS[n] for n in shm.LOOP_STATS)
_STARTUP_AT = tuple(shm.SS[n] for n in shm.STARTUP_STATS)
_SERVICE_AT = tuple(shm.SS[n] for n in shm.SERVICE_STATS)
_RTT_AT = tuple(shm.SS[n] for n in shm.LINK_STATS)
_LINK_AT = tuple(shm.SS[n] for n in ("driver_lost", "driver_late", "driver_dup", "driver_misses"))


def new_loop_vectors(period_ns: int, margin_ns: int, dt: float) -> tuple[IVec, Vec]:
    li = np.zeros(N_LI, dtype=np.int64)
    li[LI.PERIOD_NS] = period_ns
    li[LI.MARGIN_NS] = margin_ns
    li[LI.STALE_CURSOR] = -2
    li[LI.N_END] = NEVER
    li[LI.STEADY_AT] = STARTUP_TICKS
    li[LI.WAKE_FD] = -1
    li[LI.TRIP_JOINT] = -1
    lf = np.zeros(N_LF)
    lf[LF.DT] = dt
    lf[LF.LOAD_AT] = math.inf
    return li, lf


def new_histograms() -> npt.NDArray[np.float64]:
    """The timing histograms, one row each: lateness, period, compute, publish, service, link round trip."""
    return np.stack([new_histogram() for _ in range(6)])


H_LATE, H_PERIOD, H_COMPUTE, H_PUBLISH, H_SERVICE, H_RTT = 0, 1, 2, 3, 4, 5


class Tick(NamedTuple):
    """The tick's vectors (the loop's own, by reference): a row per joint of those app.rt.core.rt_tick
    takes per joint, the plan's (one plan, on the joints of `column`), and the rig's sample."""

    cs: Vec  # joints × controller state
    g: Vec  # joints × gains
    m: Vec  # joints × model
    y: Vec  # joints × measurements
    ref: Vec  # joints × references
    frame: Vec  # joints × sensor frame
    sup: Vec  # joints × supervisor state
    supcfg: Vec  # joints × supervisor settings
    prog: Vec
    plan: Vec
    idle: Vec  # the plan vector of a joint the plan does not target (never active)
    prog_out: Vec
    sample: Vec  # the tick's sample: a row per joint (joints × channels)
    row: Vec  # the same sample as the ring's row (a view of it)
    inertia: Vec  # each joint's inertia the samples record, kg·m²
    status: IVec  # each joint's read status this tick (drivers.protocol.Status)
    dp: Vec  # each joint's Δp command this tick, kg/cm²
    column: IVec  # each joint's column of the running plan's program (−1: the plan does not drive it)


def scratch_tick(tv: Tick) -> Tick:
    """Copies of a tick's vectors (the row a view of the copied sample, as the loop's): for warming
    the compiled code up on what it will run, without touching the loop's own."""
    d = {k: v.copy() for k, v in tv._asdict().items()}
    d["row"] = d["sample"].reshape(-1)
    return Tick(**d)


class Seg(NamedTuple):
    """What a tick publishes to: the segment's ring and records with their buffers, the histograms."""

    header: IVec
    ring_seq: Vec
    ring: Vec
    state_rec: Vec
    state_buf: Vec
    stats_rec: Vec
    stats_buf: Vec
    hists: Vec


# -- the pieces both paths share ---------------------------------------------------------------


@jit
def publish_state(rec: Vec, buf: Vec, t: float, tv: Tick, li: IVec) -> None:
    """The state record: the dynamic fields (STATE_DYNAMIC: joint 0's where they name a joint's;
    JOINT_DYNAMIC: each joint's) from the tick's vectors, the rest as Python left them in buf."""
    cs, plan = tv.cs, tv.plan
    law = cs[0, C.LAW]
    buf[_ST_AT[0]] = t
    buf[_ST_AT[1]] = law
    buf[_ST_AT[2]] = cs[0, C.FAULT]
    buf[_ST_AT[3]] = cs[0, C.FAULT_T]
    buf[_ST_AT[4]] = tv.ref[0, 0]
    buf[_ST_AT[5]] = cs[0, C.TAU_REF]
    buf[_ST_AT[6]] = plan[PL.ACTIVE]
    buf[_ST_AT[7]] = plan[PL.T]
    buf[_ST_AT[8]] = tv.prog[Prog.DURATION]
    buf[_ST_AT[9]] = cs[0, C.ADAPT_N] if int(law) == Law.PI_MBPI_ADAPTIVE else math.nan
    buf[_ST_PLAN_JOINT] = li[LI.PLAN_JOINT]
    buf[_ST_TRIP_JOINT] = li[LI.TRIP_JOINT]
    for j in range(cs.shape[0]):
        at = _JS0 + j * _JSW
        law_j = cs[j, C.LAW]
        buf[at + _JST_AT[0]] = law_j
        buf[at + _JST_AT[1]] = cs[j, C.FAULT]
        buf[at + _JST_AT[2]] = cs[j, C.FAULT_T]
        buf[at + _JST_AT[3]] = tv.ref[j, 0]
        buf[at + _JST_AT[4]] = cs[j, C.TAU_REF]
        buf[at + _JST_AT[5]] = cs[j, C.ADAPT_N] if int(law_j) == Law.PI_MBPI_ADAPTIVE else math.nan
    write_record(rec, buf)


@jit
def publish_stats(rec: Vec, buf: Vec, li: IVec, hists: Vec) -> None:
    """The statistics record: STATS_COMPILED from the histograms and counters, the rest as Python
    left them in buf (the driver's link counters, what the OS granted)."""
    buf[_LOOP_AT[0]] = li[LI.K]
    buf[_LOOP_AT[1]] = li[LI.OVERRUNS]
    buf[_LOOP_AT[2]] = li[LI.MISSED_OUTER]
    for h in range(3):  # lateness, compute, period: p50, p99, p99.9, max
        row = hists[(H_LATE, H_COMPUTE, H_PERIOD)[h]]
        buf[_LOOP_AT[3 + 4 * h]] = percentile(row, 0.5) / 1e3
        buf[_LOOP_AT[4 + 4 * h]] = percentile(row, 0.99) / 1e3
        buf[_LOOP_AT[5 + 4 * h]] = percentile(row, 0.999) / 1e3
        buf[_LOOP_AT[6 + 4 * h]] = row[T_MAX] / 1e3
    pub = hists[H_PUBLISH]
    buf[_LOOP_AT[15]] = percentile(pub, 0.5) / 1e3
    buf[_LOOP_AT[16]] = percentile(pub, 0.99) / 1e3
    buf[_LOOP_AT[17]] = pub[T_MAX] / 1e3
    p50 = percentile(hists[H_PERIOD], 0.5)
    buf[_LOOP_AT[18]] = 1e9 / p50 if p50 > 0.0 else 0.0
    buf[_STARTUP_AT[0]] = li[LI.STEADY]
    service = hists[H_SERVICE]
    buf[_SERVICE_AT[0]] = service[0]  # T_COUNT
    buf[_SERVICE_AT[1]] = percentile(service, 0.5) / 1e3
    buf[_SERVICE_AT[2]] = percentile(service, 0.99) / 1e3
    buf[_SERVICE_AT[3]] = service[T_MAX] / 1e3
    rtt = hists[H_RTT]
    buf[_RTT_AT[0]] = rtt[0]  # T_COUNT
    buf[_RTT_AT[1]] = percentile(rtt, 0.5) / 1e3
    buf[_RTT_AT[2]] = percentile(rtt, 0.99) / 1e3
    buf[_RTT_AT[3]] = percentile(rtt, 0.999) / 1e3
    buf[_RTT_AT[4]] = rtt[T_MAX] / 1e3
    write_record(rec, buf)


@jit
def recorder_behind(li: IVec, header: IVec, capacity: int) -> bool:
    """Faster than real time: the recorder's cursor more than half the ring behind (and not given up)."""
    if li[LI.FASTER] == 0:
        return False
    cursor = header[RECORDER_NEXT_WORD]
    return cursor >= 0 and header[HEAD_WORD] - cursor > capacity // 2 and cursor != li[LI.STALE_CURSOR]


@jit
def tick_wait(li: IVec) -> int:
    """Wait for tick K's deadline (none at speed 0); note its wake, lateness and period. Returns K."""
    k = li[LI.K]
    period = li[LI.PERIOD_NS]
    if period > 0:
        deadline = li[LI.START_NS] + (k - li[LI.K0]) * period
        wake = wait_until(deadline, li[LI.MARGIN_NS])
    else:
        wake = monotonic_ns()
        deadline = wake
    li[LI.WAKE] = wake
    li[LI.LATE] = wake - deadline
    li[LI.PERIOD_LAST] = wake - li[LI.PREV_WAKE]
    li[LI.PREV_WAKE] = wake
    return k


@jit
def tick_end(li: IVec, lf: Vec, tv: Tick, seg: Seg) -> int:
    """After the tick's I/O: publish its sample, beat, publish state (200 Hz) and statistics
    (10 Hz), count the tick; returns the events (Ev) Python must see before the next tick."""
    k = li[LI.K]
    t = k * lf[LF.DT]
    header, ring, cs, plan = seg.header, seg.ring, tv.cs, tv.plan
    p0 = monotonic_ns()
    ring_publish(header, seg.ring_seq, ring, tv.row)
    p1 = monotonic_ns()
    li[LI.PUBLISH] = p1 - p0
    period = li[LI.PERIOD_NS]
    ev = 0
    if k % HEALTH_EVERY == 0:
        header[HEARTBEAT_WORD] += 1  # 200 Hz is plenty for health checks
        header[HEARTBEAT_NS_WORD] = p1
        if period > 0 and li[LI.LATE] > period:
            li[LI.MISSED_OUTER] += 1
    if header[CMD_TAIL_WORD] > li[LI.CMD_DONE]:
        ev |= _EV_COMMAND
    active = plan[PL.ACTIVE] != 0.0
    if active and (plan[PL.DONE] != 0.0 or cs[0, C.FAULT] != 0.0 or plan[PL.T] >= lf[LF.LOAD_AT]):
        ev |= _EV_PLAN  # (a trip on any joint trips joint 0 too: spread_trip)
    if k % STATE_EVERY == 0:
        publish_state(seg.state_rec, seg.state_buf, t, tv, li)
    if recorder_behind(li, header, ring.shape[0]):
        ev |= _EV_RECORDER  # waited for before the next tick
    li[LI.K] = k + 1
    li[LI.PENDING] = 1
    li[LI.TICK_END] = monotonic_ns()
    if (k + 1) % STATS_EVERY == 0:
        publish_stats(seg.stats_rec, seg.stats_buf, li, seg.hists)
        ev |= _EV_STATS
    return ev


@jit
def tick_done(li: IVec, hists: Vec, stats_buf: Vec) -> None:
    """Record the last tick's timings: compute is its own work (wake to tick_end, the driver's I/O
    included); Python's work after it, if any ran (SERVICED), is its service time. An overrun is
    the two together passing the next deadline.

    At STEADY_AT the start-up's figures move to the startup_* statistics and the histograms and
    counters start afresh: a published maximum then means steady state's maximum."""
    if li[LI.PENDING] == 0:
        return
    li[LI.PENDING] = 0
    done = monotonic_ns()
    wake = li[LI.WAKE]
    late = li[LI.LATE]
    period = li[LI.PERIOD_NS]
    end = li[LI.TICK_END]
    if period > 0 and done > wake - late + period:
        li[LI.OVERRUNS] += 1
    record_tick(hists[H_LATE], hists[H_PERIOD], hists[H_COMPUTE], hists[H_PUBLISH],
                float(late), float(li[LI.PERIOD_LAST]), float(end - wake), float(li[LI.PUBLISH]))  # fmt: skip
    if li[LI.SERVICED] != 0:
        li[LI.SERVICED] = 0
        record(hists[H_SERVICE], float(done - end))
    if li[LI.K] == li[LI.STEADY_AT] and li[LI.STEADY] == 0:
        end_startup(li, hists, stats_buf)


@jit
def end_startup(li: IVec, hists: Vec, stats_buf: Vec) -> None:
    """Start-up ends here: its figures move to the startup_* statistics, the histograms and
    counters start afresh (tick_done at STEADY_AT; a bench after its own warm-up)."""
    stats_buf[_STARTUP_AT[1]] = li[LI.K]
    stats_buf[_STARTUP_AT[2]] = li[LI.OVERRUNS]
    stats_buf[_STARTUP_AT[3]] = li[LI.MISSED_OUTER]
    stats_buf[_STARTUP_AT[4]] = hists[H_LATE, T_MAX] / 1e3
    stats_buf[_STARTUP_AT[5]] = hists[H_COMPUTE, T_MAX] / 1e3
    hists[:, :] = 0.0
    li[LI.OVERRUNS] = 0
    li[LI.MISSED_OUTER] = 0
    li[LI.STEADY] = 1


@jit
def next_tick(li: IVec, seg: Seg) -> int:
    """Record the last tick's timings, then wait for the next: its number, or −1 at the run's end."""
    tick_done(li, seg.hists, seg.stats_buf)
    if li[LI.K] >= li[LI.N_END]:
        return -1
    return tick_wait(li)


@jit
def control(li: IVec, tv: Tick, t: float, dt: float) -> None:
    """The tick's safety, law and plan (rt_tick) for every joint on its rows, the plan on the joints
    it drives (each its column of the program; the others hold their references): the Δp commands
    in tv.dp. A trip on one joint trips all."""
    for j in range(tv.cs.shape[0]):
        col = tv.column[j]
        plan = tv.plan if col >= 0 else tv.idle
        tv.dp[j] = rt_tick(tv.cs[j], tv.g[j], tv.m[j], tv.y[j], tv.ref[j], tv.frame[j], tv.status[j], tv.sup[j],
                           tv.supcfg[j], tv.prog, plan, tv.prog_out, t, dt, tv.inertia[j],
                           tv.sample[j : j + 1], max(col, 0))  # fmt: skip
    spread_trip(li, tv.cs, t)


@jit
def spread_trip(li: IVec, cs: Vec, t: float) -> None:
    """A fault on one joint puts every joint in the safe state: the first joint tripped (the lowest
    index among those of one tick) is the rig's trip (LI.TRIP_JOINT), its fault latched on the others."""
    n = cs.shape[0]
    first = li[LI.TRIP_JOINT]
    if first < 0:
        for j in range(n):
            if cs[j, C.FAULT] != 0.0:
                first = j
                break
        if first < 0:
            return
        li[LI.TRIP_JOINT] = first
    code = int(cs[first, C.FAULT])
    for j in range(n):
        if cs[j, C.FAULT] == 0.0:
            trip(cs[j], code, t)


@jit
def finish_tick(li: IVec, lf: Vec, tv: Tick, seg: Seg) -> int:
    """tick_end, and at its 10 Hz a look for what only Python can handle (a signal, the supervisor
    gone, a trip to describe); the events a compiled loop returns for (0: go on)."""
    ev = tick_end(li, lf, tv, seg)
    if ev & _EV_STATS:
        ev &= ~_EV_STATS
        if signalled(li[LI.WAKE_FD]) or orphaned(li[LI.PARENT_PID]):
            ev |= _EV_SIGNAL
        if tv.cs[0, C.FAULT] == 0.0:
            li[LI.TRIP_TOLD] = 0
            li[LI.TRIP_LINK_FAULT] = 0
        elif li[LI.TRIP_TOLD] == 0:
            li[LI.TRIP_TOLD] = 1
            ev |= _EV_TRIP
    return ev


# -- the whole loop, for the simulator ---------------------------------------------------------


@jit
def run_sim(li: IVec, lf: Vec, tv: Tick, xs: tuple[Vec, ...], pps: tuple[Vec, ...], noises: tuple[Vec, ...],
            rngs: tuple[np.random.Generator, ...], seg: Seg) -> int:  # fmt: skip
    """Tick the simulated joints until an event needs Python; returns the events (Ev).

    The simulator's read and write are its compiled plant (drivers.sim.plant), as SimHardware
    calls them, for each joint on its own arrays (xs, pps, noises, rngs: one per joint): noise
    drawn in blocks from the joint's generator (the same stream), the plant advanced by exactly the
    tick's period with the command held. A rig's joints draw alike, so one cursor serves all.
    """
    dt = lf[LF.DT]
    n = len(xs)
    while True:
        k = next_tick(li, seg)
        if k < 0:
            return _EV_END
        t = k * dt
        nk = li[LI.NOISE_K]
        if nk + N_NOISE > noises[0].shape[0]:
            for j in range(n):
                noise, rng = noises[j], rngs[j]
                for i in range(noise.shape[0]):
                    noise[i] = rng.standard_normal()
            nk = 0
        for j in range(n):
            sense(xs[j], pps[j], noises[j], nk, tv.frame[j])
        li[LI.NOISE_K] = nk + N_NOISE
        control(li, tv, t, dt)  # spreads its trips itself
        bad = False
        for j in range(n):
            dp = tv.dp[j]
            advance(xs[j], pps[j], dp, dt)  # the valves see 0 for a NaN
            if not math.isfinite(dp):
                trip(tv.cs[j], _DRIVER_FAULT, t)
                bad = True
        if bad:  # a driver fault on a joint: every joint to its safe state, this tick
            spread_trip(li, tv.cs, t)
        ev = finish_tick(li, lf, tv, seg)
        if ev != 0:
            return ev


# -- the whole loop, for a compiled link (the testbed) ------------------------------------------


@jit
def _latch_link_fault(li: IVec, cs: Vec, link: Link) -> None:
    """Keep the link's fault a trip latches on (its words are described later, at 10 Hz, when later
    errors of the tripped loop have replaced the link's last fault)."""
    if cs[C.FAULT] == 0.0:
        li[LI.TRIP_LINK_FAULT] = link.lk[LK.LAST_FAULT] + 1


@jit
def run_link(li: IVec, lf: Vec, tv: Tick, link: Link, link_trips: IVec, seg: Seg) -> int:
    """Tick the joint over the testbed's link until an event needs Python; returns the events (Ev).
    The link carries one joint (its protocol's version 1): the rig's first.

    The link's read and write are drivers.testbed.link's, as TestbedHardware calls them; a read's
    ERROR trips with link_trips[its LinkFault] (the loop's reading of each fault), a write's with
    a driver fault. The statistics carry the link's counters, as Python's publication does.
    """
    dt = lf[LF.DT]
    while True:
        k = next_tick(li, seg)
        if k < 0:
            return _EV_END
        t = k * dt
        status = link_read(link, tv.frame[0])
        cs = tv.cs[0]
        if status == _ERROR:
            _latch_link_fault(li, cs, link)
            trip(cs, link_trips[link.lk[LK.LAST_FAULT]], t)
        tv.status[0] = status
        record_round_trips(li, link, seg.hists[H_RTT])
        control(li, tv, t, dt)
        if link_write(link, tv.dp[0]) == _ERROR:
            _latch_link_fault(li, cs, link)
            trip(cs, _DRIVER_FAULT, t)
            spread_trip(li, tv.cs, t)
        if (k + 1) % STATS_EVERY == 0:  # the statistics tick_end publishes carry the link's counters
            lk, buf = link.lk, seg.stats_buf
            buf[_LINK_AT[0]] = lk[LK.LOST]
            buf[_LINK_AT[1]] = lk[LK.LATE]
            buf[_LINK_AT[2]] = lk[LK.DUPLICATE]
            buf[_LINK_AT[3]] = lk[LK.NO_DATA_READS]
        ev = finish_tick(li, lf, tv, seg)
        if ev != 0:
            return ev


@jit
def record_round_trips(li: IVec, link: Link, hist: Vec) -> None:
    """The link's round trips recorded since the last call (its ring holds them), into the histogram."""
    n = link.lk[LK.RTT_COUNT]
    cap = link.rtt_s.shape[0]
    seen = max(li[LI.RTT_SEEN], n - cap)
    if seen > n:  # the link's counters started afresh (activate)
        seen = 0
    for i in range(seen, n):
        record(hist, link.rtt_s[i % cap] * 1e9)
    li[LI.RTT_SEEN] = n


@jit
def bare_ticks(n: int, period_ns: int, margin_ns: int, hist: Vec) -> None:
    """n ticks of the loop's own wait with no work: the lateness this machine gives any loop
    (the baseline `softarm bench loop` measures the loop against, in the same run)."""
    start = monotonic_ns() + 1_000_000
    for k in range(n):
        deadline = start + k * period_ns
        wake = wait_until(deadline, margin_ns)
        record(hist, float(wake - deadline))
