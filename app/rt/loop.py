"""The fixed-rate control loop: 2 kHz inner, 200 Hz outer, from one monotonic clock.

Absolute deadlines; sleep until shortly before each, then spin. Where the OS lets it,
SCHED_FIFO, CPU affinity and locked memory; where not, it says so once and goes on.
On the simulator and on the testbed the loop itself is compiled (app.rt.fastloop.run_sim,
run_link: the plant, or the link's socket, called from machine code): Python runs only for
commands, plan events, a signal and the supervisor's death. A driver whose I/O is Python (the
mock, any subclass overriding read or write) runs the same compiled pieces around its read and
write, one call each per tick.
After start-up the garbage collector is run and frozen, and a tick allocates no
containers. Overruns are counted, never absorbed: a late tick still runs, and the plant
behind a simulated driver advances by exactly each tick's period.
"""

from __future__ import annotations

import contextlib
import gc
import json
import logging
import math
import os
import signal
import time
from dataclasses import replace
from typing import Any

import numpy as np

from app.channels import N_CHANNELS, TICK_HZ
from app.control.compiled import bumpless, reset_fault, trip
from app.control.gains import PRESETS, model_vector, resolve
from app.control.laws import LAW_NAMES, LAWS
from app.control.layout import FAULT_NAMES, N_MEAS, N_REF, C, Fault, Law, M, R, Y
from app.control.state import new_cstate
from app.experiments.program import (
    MAX_LOAD_KG,
    N_PROGRAM_OUT,
    PROGRAM_LEN,
    Prog,
    ProgKind,
    plan_gains,
    reference_at,
)
from app.names import PRESET_NAMES
from app.rt import fastloop, lifeline, locks, shm, trips
from app.rt.commands import REASON_TEXT, Reason, apply_gains
from app.rt.core import PL, new_plan_state, rt_tick
from app.rt.dispatch import handle_commands
from app.rt.fastloop import LF, LI, Ev
from app.rt.runbook import RunBook
from app.rt.safety import Q, new_supervisor, reset_supervisor, supervisor_config
from drivers.native import orphaned, signalled
from drivers.params import JointParams
from drivers.protocol import (
    FaultKind,
    Hardware,
    RunsCompiled,
    RunsCompiledLink,
    Status,
    capabilities,
    new_sensor_frame,
)
from drivers.realtime import RealtimeSetup, logs_off_the_clock, setup_realtime, spin_us
from drivers.testbed.link import Link, new_link
from drivers.words import VectorWord

log = logging.getLogger(__name__)

_ERROR = int(Status.ERROR)  # the tick compares a plain int: an IntEnum lookup costs ~0.07 µs

# How a driver's ERROR trips the controller: a link that timed out is a sensor timeout.
TRIP_FOR: dict[FaultKind, Fault] = {
    FaultKind.NONE: Fault.DRIVER,
    FaultKind.DEVICE: Fault.DRIVER,
    FaultKind.LINK_TIMEOUT: Fault.SENSOR_TIMEOUT,
}


def _sleep_until(deadline_ns: int, margin_ns: int) -> None:
    """Sleep until margin_ns before the deadline (perf_counter ns), then spin to it, in the interpreter:
    the wait of every tick that talks to a socket (see ControlLoop._wait_interpreted)."""
    remaining = deadline_ns - time.perf_counter_ns() - margin_ns
    if remaining > 0:
        time.sleep(remaining * 1e-9)
    while time.perf_counter_ns() < deadline_ns:
        pass


class DriverError(RuntimeError):
    """The driver refused to come up (a device that does not answer): its message is one line for
    the operator, naming the driver and what it said."""


class ControlLoop:
    """Runs one Hardware at 2 kHz and publishes everything on a shared-memory segment.

    `speed` scales the clock: 1 is real time, X runs X times faster (simulator only),
    0 runs as fast as it can. Loop time (`t_s` in samples) is always simulated time.
    The driver's optional features are found once, here (`caps`); the tick only calls them.
    Those only a simulation has (a load, plant changes, a clamp) count only on a simulated driver.
    """

    def __init__(
        self,
        hw: Hardware,
        name: str = shm.DEFAULT_NAME,
        model: JointParams | None = None,
        speed: float = 1.0,
        controller: str = "off",
        margin_us: float | None = None,
        rig: str | None = None,
        recorder_give_up_s: float = 1.0,
        calibration: str | None = None,
        recorder_stuck_s: float = 10.0,
        angle_limit_rad: float | None = None,
    ) -> None:
        if speed != 1.0 and not hw.simulated:
            raise ValueError("speed: only the simulator runs faster than real time")
        self.hw = hw
        caps = capabilities(hw)
        self.caps = caps if hw.simulated else replace(caps, load=None, params=None, clamp=None)
        self.name = name
        self.model = model or JointParams()
        self.calibration = calibration  # the profile self.model came from (None: the paper's, or --model)
        self.speed = speed
        self.dt = 1.0 / TICK_HZ
        self.period_ns = 0 if speed == 0.0 else round(1e9 * self.dt / speed)
        self.margin_us = margin_us  # None: the spin for the priority open() gets (drivers.realtime.spin_us)
        self.margin_ns = round((margin_us if margin_us is not None else spin_us(RealtimeSetup())) * 1e3)
        self.angle_limit_rad = angle_limit_rad  # a rig's joint limit tighter than its muscles' (None: theirs)
        self.m = model_vector(self.model, limit_rad=angle_limit_rad)
        self.cs = new_cstate()
        self.y = np.zeros(N_MEAS)
        self.ref = np.zeros(N_REF)
        self.frame = new_sensor_frame()
        self.sup = new_supervisor()
        # Missing packets trip after 10 ms, or after the link's own timeout if it allows more.
        link_timeout_s = self.caps.link_timeout.timeout_s if self.caps.link_timeout is not None else 0.0
        self.supcfg = supervisor_config(self.model, timeout_s=max(0.01, float(link_timeout_s)))
        self.prog = np.zeros(PROGRAM_LEN)
        self.plan = new_plan_state()
        self.prog_out = np.zeros(N_PROGRAM_OUT)
        self.sample = np.zeros((1, N_CHANNELS))  # the tick's sample, as a one-row table
        self.sample_row = self.sample[0]
        # Every preset keeps its own gains; the active one's vector is what the tick reads.
        self.gains = {n: resolve(n)[1].to_vector() for n in PRESET_NAMES}
        self.controller = PRESET_NAMES.index(controller)
        self.g = self.gains[controller].copy()
        # The loop's counters and deadlines (LI) and its floats (LF): shared with the compiled loop.
        self.li, self.lf = fastloop.new_loop_vectors(self.period_ns, self.margin_ns, self.dt, self.model.J)
        self.hists = fastloop.new_histograms()
        self.hist_late = self.hists[fastloop.H_LATE]
        self.hist_compute = self.hists[fastloop.H_COMPUTE]
        self.hist_period = self.hists[fastloop.H_PERIOD]
        self.hist_publish = self.hists[fastloop.H_PUBLISH]
        self.hist_service = self.hists[fastloop.H_SERVICE]
        self.hist_rtt = self.hists[fastloop.H_RTT]
        self.runs = RunBook()  # the plan's and the recording's runs (app.rt.runbook)
        self.load_kg = 0.0
        self.rt = RealtimeSetup()
        self._stop = False
        self.rig = rig  # the device this loop drives (app.rt.locks.rig_of), held for its lifetime
        self.parent_pid: int | None = None  # a supervisor to stop with (app.rt.lifeline)
        self._locks: list[locks.Lock] = []
        self._logs = contextlib.ExitStack()  # in real time, the log's writer off the loop's thread
        self.recorder_give_up_ns = round(recorder_give_up_s * 1e9)  # a dead recorder's cursor: waited this long
        self.recorder_stuck_ns = round(recorder_stuck_s * 1e9)  # a live one's: this long (it may be writing a file)
        self._state_buf = np.zeros(shm.N_STATE)
        self._stats_buf = np.zeros(shm.N_STATS)
        self.writer: shm.SegmentWriter | None = None
        self._load_kg_due = 0.0  # a pending load's mass (due at plan time lf[LOAD_AT])
        self._wake_w: int | None = None  # the signal wake-up pipe's write end while run() runs
        self._configured = False  # the driver configured (run() brings it up: see open)
        self._active = False  # ...and activated
        self._described: tuple[int, float] = (0, 0.0)  # the trip last described (_describe_trip)
        self._latched_detail: str | None = None  # a Python driver's words for the trip it latched

    # -- the counters the compiled loop keeps (LI, LF) ------------------------------------

    # Words of the loop vector the compiled loop keeps.
    ticks = VectorWord(LI.K, "li")
    overruns = VectorWord(LI.OVERRUNS, "li")
    missed_outer = VectorWord(LI.MISSED_OUTER, "li")
    cmd_done = VectorWord(LI.CMD_DONE, "li")
    _stale_cursor = VectorWord(LI.STALE_CURSOR, "li")  # a recorder cursor given up on (a dead one is not waited for)

    @property
    def inertia_kgm2(self) -> float:
        """What the samples record as the joint's inertia; read from the driver where it changes."""
        return float(self.lf[LF.INERTIA])

    @inertia_kgm2.setter
    def inertia_kgm2(self, j: float) -> None:
        self.lf[LF.INERTIA] = j

    @property
    def _load_due(self) -> tuple[float, float] | None:
        """(kg, plan time) of a pending load."""
        at = float(self.lf[LF.LOAD_AT])
        return None if math.isinf(at) else (self._load_kg_due, at)

    @_load_due.setter
    def _load_due(self, due: tuple[float, float] | None) -> None:
        self._load_kg_due, self.lf[LF.LOAD_AT] = due if due is not None else (0.0, math.inf)

    # -- lifecycle -----------------------------------------------------------------------

    def open(self, realtime: bool = False) -> None:
        """Claim the segment and the rig, compile everything the loop calls, take the OS's real-time
        settings (`realtime`, in real time only), create the segment.

        The driver is neither configured nor activated here: run() brings it up right before
        the first tick, once everything the loop needs before it is live (compiling, locking
        memory, the segment, the collector) has happened. A device that streams (the testbed)
        is asked to expect commands only when they start: any gap before them is a command
        timeout at the device (50 ms), a safe-state episode nobody asked for. First of all it
        claims the segment and the rig (app.rt.locks): UsageError if another process has them.
        """
        self._locks = locks.claim_control(self.name, self.rig)
        try:
            self._open(realtime)
        except BaseException:
            self._logs.close()
            locks.release_all(self._locks)
            raise

    def _open(self, realtime: bool) -> None:
        self._warm_up()
        if realtime and self.speed == 1.0:
            self._logs.enter_context(logs_off_the_clock())  # a warning's write never holds a tick
            self.rt = setup_realtime()
        if self.margin_us is None:  # the spin for the priority granted, not for the one asked for
            self.margin_ns = round(spin_us(self.rt) * 1e3)
            self.li[LI.MARGIN_NS] = self.margin_ns
        self._read_inertia()
        log.info("driver %s: %s", self.hw.name, ", ".join(self.caps.names()) or "no optional features")
        extra = {
            "presets": list(PRESET_NAMES),
            "laws": {int(k): v for k, v in LAW_NAMES.items()},
            "faults": {int(k): v for k, v in FAULT_NAMES.items()},
            "reasons": {int(k): v for k, v in REASON_TEXT.items()},
            "driver": self.hw.name,
            "simulated": self.hw.simulated,
            "tick_hz": TICK_HZ,
            "model": self.model.model_dump(),
            "angle_limit_rad": float(self.m[M.PHIMAX]),
            "spin_us": self.margin_ns / 1e3,
        }
        self.writer = shm.SegmentWriter(self.name, extra)
        self.publish_plant()
        self.publish_model()
        self.publish_gains()
        self.publish_state(0.0)

    def _bring_up(self) -> None:
        """Configure and activate the driver, back to back, right before the first tick (see open).

        DriverError if the driver refuses (a device that does not answer): one line, naming it."""
        if self.hw.configure() != Status.OK:
            raise DriverError(f"driver {self.hw.name}: {self._driver_fault_text('configure')}")
        self._configured = True
        self._read_inertia()
        if self.hw.activate() != Status.OK:
            raise DriverError(f"driver {self.hw.name}: {self._driver_fault_text('activate')}")
        self._active = True

    def _driver_fault_text(self, step: str) -> str:
        """Why a driver's configure or activate failed, in its own words where it has them."""
        explains = self.caps.explains
        return explains.fault_detail if explains is not None else f"{step} failed"

    def _warm_up(self) -> None:
        """Call every compiled function once on scratch copies: no JIT or cache load in a tick."""
        cs, sup = self.cs.copy(), self.sup.copy()
        y, ref, plan = self.y.copy(), self.ref.copy(), self.plan.copy()
        plan[PL.ACTIVE] = 1.0
        frame = np.zeros_like(self.frame)
        for status in (0, 1, 2):
            rt_tick(cs, self.g.copy(), self.m, y, ref, frame, status, sup, self.supcfg, self.prog, plan,
                    self.prog_out.copy(), 0.0, self.dt, self.model.J, self.sample.copy())  # fmt: skip
        bumpless(cs, int(Law.PID), self.g.copy(), self.m, y, ref)
        trip(cs, int(Fault.ESTOP), 0.0)
        reference_at(self.prog, 0.0, self.prog_out.copy())
        self._warm_up_loop()

    def _warm_up_loop(self) -> None:
        """Every piece of the compiled loop once, on a scratch ring and scratch vectors."""
        li, lf = fastloop.new_loop_vectors(self.period_ns, 0, self.dt, self.model.J)
        hists = fastloop.new_histograms()
        header = np.zeros(shm.N_HEADER_WORDS, dtype=np.int64)
        ring_seq, ring = np.zeros(4), np.zeros((4, N_CHANNELS))
        state, stats = np.zeros(shm.N_STATE), np.zeros(shm.N_STATS)
        li[LI.N_END] = 2
        seg = fastloop.Seg(header, ring_seq, ring, state, state.copy(), stats, stats.copy(), hists)
        tv = fastloop.Tick(*(v.copy() for v in self._tick_vectors()))
        fastloop.tick_wait(li)
        fastloop.tick_end(li, lf, tv, seg)
        fastloop.tick_done(li, hists, stats)
        fastloop.end_startup(li, hists, stats)
        signalled(-1)
        orphaned(0)
        fastloop.recorder_behind(li, header, 4)
        fastloop.publish_state(state, state.copy(), 0.0, tv.cs, tv.ref, tv.plan, tv.prog)
        fastloop.publish_stats(stats, stats.copy(), li, hists)
        plant = self.caps.compiled.compiled_plant() if self.caps.compiled is not None else None
        if plant is not None:
            li[LI.K] = 0
            fastloop.run_sim(li, lf, tv, plant.x.copy(), plant.pp.copy(), plant.noise.copy(),
                             np.random.default_rng(0), seg)  # fmt: skip
        if self.caps.compiled_link is not None:  # a link with no socket: every read is an ERROR
            li[LI.K] = 0
            link_trips = np.zeros(len(self.caps.compiled_link.link_fault_kinds), dtype=np.int64)
            fastloop.run_link(li, lf, tv, new_link(8, 2, 1, 1.0), link_trips, seg)

    def stats_snapshot(self) -> dict[str, float]:
        """The statistics as last published (shm.STATS_FIELDS by name), from the loop's own buffer."""
        return {n: float(self._stats_buf[i]) for n, i in shm.SS.items()}

    def fault_name(self) -> str | None:
        """The latched trip's cause (None: none)."""
        fault = int(self.cs[C.FAULT])
        return FAULT_NAMES.get(Fault(fault), str(fault)) if fault else None

    def request_stop(self, *_: object) -> None:
        """Stop at the next 10 Hz check: as a signal handler, or called from code (another thread):
        then its byte on the wake-up pipe is what the compiled loop sees."""
        self._stop = True
        if self._wake_w is not None:
            with contextlib.suppress(OSError):  # full (a stop is pending anyway) or closed meanwhile
                os.write(self._wake_w, b"\0")

    def close(self) -> None:
        """Stop the plan, ramp to the safe state, end the open runs as aborted (their samples run
        to the end of the ramp: a run shows the joint until it was safe), release the driver,
        remove the segment.

        The ramp's ticks keep the loop's period (a testbed sees Δp fall at the off rate, not a
        step to 0); only a loop running as fast as it can (speed 0) ramps unpaced.
        """
        try:
            self._close()
        finally:  # whatever failed there: its log lines written, the locks let go
            self._logs.close()
            locks.release_all(self._locks)

    def _close(self) -> None:
        writer = self.writer
        aborted: list[int] = []
        if writer is not None:
            writer.mark_stopping()  # first: the runs it ends now are cut by the stop, not aborted by anyone
            aborted = self._end_runs()
        self.cs[C.LAW] = float(Law.OFF)
        t = self.ticks * self.dt
        deadline = time.perf_counter_ns()
        for _ in range(int(TICK_HZ)):  # at most 1 s of ramp at the off rate
            if self.cs[C.DP] == 0.0:
                break
            if self.period_ns:
                deadline += self.period_ns
                _sleep_until(deadline, self.margin_ns)
            self._one_tick(t)
            if writer is not None:  # readers see the ramp, and a heartbeat: stopping is not hanging
                writer.publish(self.sample_row)
                writer.beat(time.monotonic_ns())
            t += self.dt
        if writer is not None:
            self.runs.end_aborted(writer, aborted)
        if self._configured:  # activated, or configured and then refused: the device is released either way
            self.hw.deactivate()
        if self.writer is not None:
            self.publish_state(t)
            self.writer.close(unlink=True)
            self.writer = None

    def _end_runs(self) -> list[int]:
        """A stopped loop leaves no run running: a plan that just completed ends completed; an
        aborted plan and a free recording stop here, and their runs (returned) end after the ramp."""
        assert self.writer is not None
        aborted: list[int] = []
        if self.plan[PL.ACTIVE] != 0.0:
            done = self.plan[PL.DONE] != 0.0
            self.finish_plan(shm.PlanStatus.COMPLETED if done else shm.PlanStatus.ABORTED, end_run=done)
            if not done:
                aborted.append(self.runs.plan_run)
        recording = self.runs.stop_recording()
        if recording is not None:
            aborted.append(recording)
        return aborted

    # -- the loop ------------------------------------------------------------------------

    def run(self, duration_s: float | None = None) -> None:
        """Tick until stopped (SIGINT/SIGTERM, request_stop) or for duration_s of loop time.

        The first run brings the driver up right before its first tick; a later run goes on
        with it (a device that streams saw no commands meanwhile, and says so)."""
        if self.writer is None:
            self.open()
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        n_end = math.inf if duration_s is None else self.ticks + round(duration_s * TICK_HZ)
        gc.collect()
        gc.freeze()
        gc.disable()
        wake_r, wake_w, old_wake = -1, -1, -1
        try:
            # A signal's byte on this pipe (written by Python's C handler) is what the compiled loop sees.
            wake_r, wake_w = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
            old_wake = signal.set_wakeup_fd(wake_w, warn_on_full_buffer=False)
            self._wake_w = wake_w
            self.li[LI.WAKE_FD] = wake_r
            self.li[LI.PARENT_PID] = self.parent_pid or 0
            if not self._active:
                self._bring_up()  # the last thing before the first tick (open's docstring says why)
            self._run(n_end)
        finally:
            if wake_w >= 0:
                signal.set_wakeup_fd(old_wake)
                self._wake_w = None
                self.li[LI.WAKE_FD] = -1
                os.close(wake_r)
                os.close(wake_w)
            gc.enable()
            gc.unfreeze()

    def _run(self, n_end: float) -> None:
        li = self.li
        li[LI.N_END] = fastloop.NEVER if math.isinf(n_end) else int(n_end)
        li[LI.START_NS] = time.perf_counter_ns() + 1_000_000
        li[LI.PREV_WAKE] = li[LI.START_NS]
        li[LI.K0] = li[LI.K]
        li[LI.FASTER] = int(self.speed != 1.0)  # simulated time only: may wait for the recorder, never in real time
        self._publish_stats()  # what the OS granted, in the record the compiled loop rewrites
        caps = self.caps
        try:
            if caps.compiled is not None:
                self._run_compiled(caps.compiled)
            elif caps.compiled_link is not None:
                self._run_link(caps.compiled_link)
            else:
                self._run_python()
        finally:
            fastloop.tick_done(li, self.hists, self._stats_buf)
            self._publish_stats()
            if self.cs[C.FAULT] != 0.0:
                self._describe_trip()  # a trip in the last ticks of a run

    def _tick_vectors(self) -> fastloop.Tick:
        """The tick's vectors for the compiled code (the loop's own arrays, by reference)."""
        return fastloop.Tick(self.cs, self.g, self.m, self.y, self.ref, self.frame, self.sup, self.supcfg,
                             self.prog, self.plan, self.prog_out, self.sample)  # fmt: skip

    def _segment(self) -> fastloop.Seg:
        """What a tick publishes to: the segment's ring and records, their buffers, the histograms."""
        w = self.writer
        assert w is not None
        return fastloop.Seg(w.header, w.ring_seq, w.ring, w.state, self._state_buf, w.stats, self._stats_buf,
                            self.hists)  # fmt: skip

    def _run_compiled(self, driver: RunsCompiled) -> None:
        """The simulator: the whole loop in machine code, Python only for the events it returns."""
        li, tv, seg = self.li, self._tick_vectors(), self._segment()
        while not self._stop:
            plant = driver.compiled_plant()  # afresh: configure and update_params replace its arrays
            assert plant is not None
            li[LI.NOISE_K] = driver.noise_k
            ev = fastloop.run_sim(li, self.lf, tv, plant.x, plant.pp, plant.noise, plant.rng, seg)
            driver.noise_k = int(li[LI.NOISE_K])
            if ev & Ev.END:
                break
            self._service(ev)

    def _run_link(self, driver: RunsCompiledLink) -> None:
        """The testbed: the whole loop in machine code, its link's I/O included; Python only for
        the events it returns."""
        link_trips = np.array([int(TRIP_FOR[kind]) for kind in driver.link_fault_kinds], dtype=np.int64)
        tv, seg = self._tick_vectors(), self._segment()
        while not self._stop:
            link = driver.compiled_link()
            assert isinstance(link, Link)
            ev = fastloop.run_link(self.li, self.lf, tv, link, link_trips, seg)
            if ev & Ev.END:
                break
            self._service(ev)

    def _run_python(self) -> None:
        """A driver whose I/O is Python: the compiled pieces after its read and write (tick, publish,
        state, statistics), one call each; the wait is the interpreter's (`_wait_interpreted`)."""
        li, lf, hists = self.li, self.lf, self.hists
        tv, seg = self._tick_vectors(), self._segment()
        tick_end, tick_done = fastloop.tick_end, fastloop.tick_done
        stats_buf = self._stats_buf
        k_end = int(li[LI.N_END])
        dt = self.dt
        while not self._stop:
            tick_done(li, hists, stats_buf)
            if li[LI.K] >= k_end:
                break
            k = self._wait_interpreted()
            self._one_tick(k * dt)
            ev = tick_end(li, lf, tv, seg)
            if ev:
                self._service(ev)

    def _wait_interpreted(self) -> int:
        """Wait for tick K's deadline as `fastloop.tick_wait` does (its li fields), but sleeping and
        spinning in the interpreter: the wait of a driver whose I/O is Python. With the testbed's
        I/O in Python and this wait compiled, two CPU burners beside a 60 s calibration over the
        emulator let it go 250 ms without the loop's commands 4–5 times; with this wait, never
        (the testbed now runs `run_link`, its I/O and wait both compiled: see the README). Returns K."""
        li = self.li
        k = int(li[LI.K])
        period = int(li[LI.PERIOD_NS])
        ns = time.perf_counter_ns
        if period > 0:
            deadline = int(li[LI.START_NS]) + (k - int(li[LI.K0])) * period
            _sleep_until(deadline, self.margin_ns)
            wake = ns()
        else:
            wake = deadline = ns()
        li[LI.WAKE] = wake
        li[LI.LATE] = wake - deadline
        li[LI.PERIOD_LAST] = wake - li[LI.PREV_WAKE]
        li[LI.PREV_WAKE] = wake
        return k

    def _service(self, ev: int) -> None:
        """What Python does between two ticks: commands, a plan's events, the lifeline; a signal's
        handler has run by now (the interpreter ran it on the compiled loop's return)."""
        if ev & (Ev.COMMAND | Ev.PLAN | Ev.RECORDER | Ev.TRIP):
            self.li[LI.SERVICED] = 1  # this time is the loop's service (published apart from compute)
        t = (self.ticks - 1) * self.dt  # the tick just run
        if ev & Ev.COMMAND:
            handle_commands(self, t)
        if ev & Ev.PLAN:
            self._plan_events()
        if ev & (Ev.COMMAND | Ev.PLAN):
            self.publish_state(t)
        if ev & Ev.RECORDER:
            assert self.writer is not None
            self._wait_for_recorder(self.writer, self.writer.capacity // 2)
        if ev & Ev.STATS and self.caps.link_counters is not None:
            self._publish_stats()  # the link's counters are Python's to read
        if self.cs[C.FAULT] != 0.0:
            self._describe_trip()
        if ev & (Ev.STATS | Ev.SIGNAL) and lifeline.orphaned(self.parent_pid):
            log.warning("the supervisor (pid %s) is gone: stopping", self.parent_pid)
            self._stop = True

    def _plan_events(self) -> None:
        """The plan's time is up, it tripped, or its load is due (what tick_end flagged)."""
        plan, cs = self.plan, self.cs
        if plan[PL.DONE] != 0.0 and plan[PL.ACTIVE] != 0.0:
            self.finish_plan(shm.PlanStatus.COMPLETED)
        if plan[PL.ACTIVE] != 0.0 and cs[C.FAULT] != 0.0:
            self.finish_plan(shm.PlanStatus.ABORTED)
        due = self._load_due
        if due is not None and plan[PL.T] >= due[1]:
            self.attach_load(due[0])
            self._load_due = None

    def _wait_for_recorder(self, writer: shm.SegmentWriter, half_ring: int) -> None:
        """Let the recorder catch up (simulated time only), so no run loses a sample.

        A cursor that has not moved for recorder_give_up_s is a dead recorder's when its process
        is gone (or none was named), for recorder_stuck_s a stuck one's while it lives (finishing
        a run's file under a loaded machine took 1.6 s): it is not waited for again (a live
        recorder moves it; a restarted one publishes its own). The loop calls this only once the
        recorder is more than half the ring behind. It beats its heartbeat while it waits: it is
        alive, only pacing simulated time (a silent second of waiting was taken for a hung loop by
        the supervisor, whose limit is the same second, and killed). It answers its mailbox while it
        waits: a command (an e-stop, the queue's next set-point) is not held for the recorder's
        seconds (a campaign once stopped on "no answer from the control loop within 2.0 s").
        """
        header, word = writer.header, int(shm.HeaderWord.RECORDER_NEXT)
        tail = int(shm.HeaderWord.CMD_TAIL)
        cursor = int(header[word])
        if cursor == self._stale_cursor:
            return
        moved_ns = time.perf_counter_ns()
        while header[word] >= 0 and writer.head - header[word] > half_ring and not self._stop:  # −1: it left
            now = time.perf_counter_ns()
            writer.beat(now)  # CLOCK_MONOTONIC, as the compiled loop's beat
            if header[word] != cursor:  # it reads on: wait on for it
                cursor, moved_ns = int(header[word]), now
            alive = shm.pid_alive(int(header[shm.HeaderWord.RECORDER_PID]))
            if now - moved_ns > (self.recorder_stuck_ns if alive else self.recorder_give_up_ns):
                self.li[LI.STALE_CURSOR] = cursor
                return
            if int(header[tail]) > self.cmd_done:  # served between the same two ticks as the wait
                handle_commands(self, (self.ticks - 1) * self.dt)
            time.sleep(0.0005)

    def _one_tick(self, t: float) -> None:
        status = int(self.hw.read(t, self.dt, self.frame))
        if status == _ERROR:
            self._driver_fault(t)
        dp = rt_tick(
            self.cs, self.g, self.m, self.y, self.ref, self.frame, status, self.sup, self.supcfg,
            self.prog, self.plan, self.prog_out, t, self.dt, self.inertia_kgm2, self.sample,
        )  # fmt: skip
        if self.hw.write(t, self.dt, dp) == _ERROR:
            self._latch_words()
            trip(self.cs, int(Fault.DRIVER), t)

    def _describe_trip(self) -> None:
        """Say once what the latched trip is (shm.DOC_TRIP, and a warning in the log): the cause,
        its threshold, and the driver's own words for a trip its ERROR caused, as they were when it
        latched. Never stops the loop: a description that fails is logged."""
        fault, t = int(self.cs[C.FAULT]), float(self.cs[C.FAULT_T])
        if (fault, t) == self._described:
            return
        self._described = (fault, t)
        try:
            text = trips.describe(fault, self.m, self.supcfg, self._driver_words(fault), self.hw.simulated)
            if self.writer is not None:
                self.writer.write_doc(shm.DOC_TRIP, trips.encode(fault, t, text))
            log.warning("tripped: %s", trips.sentence(fault, t, text))
        except Exception:
            log.exception("tripped (%s at %.3f s): its description failed", fault, t)

    def _driver_words(self, fault: int) -> str | None:
        """The driver's account of the failure the latched trip came from (None: not a driver's).

        Its words kept at the latch when its ERROR latched the trip; else, when the loop's own check
        latched it (no fresh reading for the timeout, noticed a tick before the link said so), the
        driver's present fault if it is of that trip's kind (a link that timed out: a sensor timeout).
        """
        explains, reports = self.caps.explains, self.caps.faults
        code = int(self.li[LI.TRIP_LINK_FAULT])
        if code > 0 and explains is not None:  # the compiled link's record, kept at the latch
            return explains.fault_text(code - 1)
        if self._latched_detail:  # a Python driver's words, taken at the latch
            return self._latched_detail
        if explains is not None and reports is not None:
            kind = reports.fault_kind
            if kind != FaultKind.NONE and int(TRIP_FOR[kind]) == fault:
                return explains.fault_detail
        return None

    def _driver_fault(self, t: float) -> None:
        """Name a driver's ERROR by the kind it reports: a link that timed out is a sensor timeout."""
        kind = self.caps.faults.fault_kind if self.caps.faults is not None else FaultKind.DEVICE
        self._latch_words()
        trip(self.cs, int(TRIP_FOR[kind]), t)

    def _latch_words(self) -> None:
        """A Python driver's ERROR about to trip: keep its words if this latches the trip."""
        if self.cs[C.FAULT] == 0.0 and self.caps.explains is not None:
            self._latched_detail = self.caps.explains.fault_detail

    def _read_inertia(self) -> None:
        """The joint's inertia as the driver now has it (the model's J if it cannot tell)."""
        inertia = self.caps.inertia
        self.inertia_kgm2 = inertia.inertia_kgm2 if inertia is not None else self.model.J

    # -- publication ---------------------------------------------------------------------

    def publish_state(self, t: float) -> None:
        """The state record: Python's fields here, the tick's own (fastloop.STATE_DYNAMIC) by the
        compiled code, which also republishes it at 200 Hz from this buffer."""
        assert self.writer is not None
        v = self._state_buf
        st = shm.ST
        self.runs.publish(v)
        v[st["controller"]] = self.controller
        v[st["load_kg"]] = self.load_kg
        v[st["cmd_done"]] = self.cmd_done
        v[st["speed"]] = self.speed
        v[st["simulated"]] = float(self.hw.simulated)
        v[st["dp_max_kgcm2"]] = self.model.dp_max
        v[st["angle_limit_rad"]] = self.m[M.PHIMAX]
        fastloop.publish_state(self.writer.state, v, t, self.cs, self.ref, self.plan, self.prog)

    def _publish_stats(self) -> None:
        """The statistics record: what the OS granted and the link's counters here, the timings
        (fastloop.STATS_COMPILED) by the compiled code, which also republishes it at 10 Hz."""
        assert self.writer is not None
        v = self._stats_buf
        ss = shm.SS
        v[ss["rt_fifo"]] = float(self.rt.fifo)
        v[ss["rt_affinity"]] = float(self.rt.affinity)
        v[ss["rt_mlock"]] = float(self.rt.mlock)
        link = self.caps.link_counters
        if link is not None:  # a networked driver's link counters (the testbed's LinkStats)
            c = link.stats()
            v[ss["driver_lost"]] = c.lost
            v[ss["driver_late"]] = c.late
            v[ss["driver_dup"]] = c.duplicate
            v[ss["driver_misses"]] = c.no_data_reads
        fastloop.publish_stats(self.writer.stats, v, self.li, self.hists)

    # -- what commands change (app.rt.dispatch takes the mailbox and calls these) ---------------

    @property
    def plan_running(self) -> bool:
        return self.plan[PL.ACTIVE] != 0.0

    @property
    def tripped(self) -> bool:
        return self.cs[C.FAULT] != 0.0

    def trip(self, fault: Fault, t: float) -> None:
        """Latch a trip (the safe state until a reset)."""
        trip(self.cs, int(fault), t)

    def reset_trip(self) -> None:
        """Clear the latched trip: the supervisor afresh, the controller off, holding where the joint is."""
        reset_fault(self.cs)
        self.li[LI.TRIP_TOLD] = 0  # a trip right after this reset is a new one to describe
        self.li[LI.TRIP_LINK_FAULT] = 0
        self._latched_detail = None
        reset_supervisor(self.sup)
        self.controller = PRESET_NAMES.index("off")
        self._hold_here()

    def hold(self, angle_rad: float) -> None:
        """A new set-point: hold this angle (no torque reference)."""
        self.ref[:] = 0.0
        self.ref[R.ANGLE] = angle_rad

    def _hold_here(self) -> None:
        """Hold where the joint is (0 while it reads no angle)."""
        self.hold(self.y[Y.ANGLE] if math.isfinite(self.y[Y.ANGLE]) else 0.0)

    def set_torque_reference(self, torque_nm: float) -> None:
        self.ref[R.TORQUE] = torque_nm

    def record(self, on: bool, slot: int) -> None:
        """Start or stop a free recording (its metadata: the slot's text)."""
        assert self.writer is not None
        self.runs.record(self.writer, on, self._text(slot), self.controller, self.g)

    def publish_gains(self) -> None:
        """Every preset's gains and the active ones, for readers (the API's GET /api/controller)."""
        assert self.writer is not None
        self.writer.write_gains(self.g, [self.gains[n] for n in PRESET_NAMES])

    def publish_plant(self) -> None:
        """The driver's parameters as JSON (what a run file records as its plant)."""
        assert self.writer is not None
        plant = self.caps.plant
        params = plant.params.model_dump() if plant is not None else {}
        doc: dict[str, Any] = {"driver": self.hw.name, "params": params}
        doc["load_kg"] = self.load_kg
        self.writer.write_doc(shm.DOC_PLANT, json.dumps(doc).encode())

    def _text(self, slot: int) -> np.ndarray:
        """A mailbox slot's text (its bytes up to the first NUL): a run's metadata, a model's JSON."""
        assert self.writer is not None
        text = self.writer.mailbox_text[slot]
        return text[: int(np.argmin(text))] if text[-1] == 0 else text

    def publish_model(self) -> None:
        """The controller-side model in force and its calibration profile (the gate and the recorder read it)."""
        assert self.writer is not None
        doc = {"model": self.model.model_dump(), "calibration": self.calibration}
        self.writer.write_doc(shm.DOC_MODEL, json.dumps(doc).encode())

    def set_model(self, slot: int) -> Reason:
        """Put a controller-side model in force (a calibration profile's): while no plan runs and the
        active law does not run on the model, and with this rig's geometry (its joint limits)."""
        assert self.writer is not None
        try:
            doc = json.loads(bytes(self._text(slot)).decode())
            model = JointParams.model_validate(doc["model"])
            calibration = doc.get("calibration")
        except (ValueError, KeyError, TypeError):  # ValidationError and JSONDecodeError are ValueErrors
            return Reason.INVALID_VALUE
        if calibration is not None and (not isinstance(calibration, str) or len(calibration) > 128):
            return Reason.INVALID_VALUE
        if model.angle_limit_rad != self.model.angle_limit_rad or model.p0 != self.model.p0:
            return Reason.INVALID_VALUE  # another rig's geometry: the published limits would be wrong
        if LAWS[Law(int(self.cs[C.LAW]))].uses_model:
            return Reason.MODEL_IN_USE
        self.model = model
        self.calibration = calibration
        self.m[:] = model_vector(model, limit_rad=self.angle_limit_rad)  # in place: the compiled tick holds it
        fresh = supervisor_config(model)
        self.supcfg[Q.P_MAX], self.supcfg[Q.DP_MAX] = fresh[Q.P_MAX], fresh[Q.DP_MAX]
        self._read_inertia()
        self.publish_model()
        return Reason.NONE

    def switch(self, idx: int, payload: np.ndarray | None) -> None:
        """Bumpless switch (or retune) to preset idx, optionally with gain overrides."""
        name = PRESET_NAMES[idx]
        g = self.gains[name].copy()
        if payload is not None:
            apply_gains(g, payload)
        self.g[:] = g
        if self.cs[C.LAW] == Law.OFF:  # taking over from the safe state: hold where it is
            self._hold_here()
        bumpless(self.cs, int(PRESETS[name].law), self.g, self.m, self.y, self.ref)
        self.controller = idx

    def attach_load(self, mass_kg: float) -> Reason:
        """Hang a load on the simulated joint (0: none)."""
        load = self.caps.load
        if load is None:
            return Reason.NOT_SIMULATOR
        if not (math.isfinite(mass_kg) and 0.0 <= mass_kg <= MAX_LOAD_KG):
            return Reason.INVALID_VALUE
        load.attach_load(mass_kg)
        self.load_kg = mass_kg
        self._read_inertia()
        return Reason.NONE

    def change_plant(self, t_c: float, hysteresis: float) -> Reason:
        """Change the simulated plant's PCU time constant and hysteresis (NaN: unchanged)."""
        params = self.caps.params
        if params is None:
            return Reason.NOT_SIMULATOR
        changes: dict[str, Any] = {}
        if math.isfinite(t_c):
            changes["T_C"] = t_c
        if math.isfinite(hysteresis):
            changes["hysteresis"] = hysteresis
        try:
            params.update_params(**changes)
        except ValueError:
            return Reason.INVALID_VALUE
        self._read_inertia()
        self.publish_plant()
        return Reason.NONE

    def start_plan(self, idx: int, prog: np.ndarray, overrides: np.ndarray, slot: int, t: float) -> Reason:
        """Run a checked program (app.rt.dispatch.program_reason) with preset idx and its gain
        overrides: plan time 0 is the next tick, bumpless, its run entered."""
        assert self.writer is not None
        name = PRESET_NAMES[idx]
        g = self.gains[name].copy()
        apply_gains(g, overrides)
        try:
            run_law = plan_gains(prog, PRESETS[name].law, g)
        except ValueError:
            return Reason.NO_TORQUE_LOOP
        self.prog[:] = prog
        clamp = self.caps.clamp if math.isfinite(prog[Prog.CLAMP]) else None
        if clamp is not None:
            clamp.clamp(float(prog[Prog.CLAMP]))
            self.supcfg[Q.CLAMPED] = 1.0
        self.g[:] = g
        self.plan[:] = 0.0
        self.plan[PL.T0] = t + self.dt  # plan time 0 is the next tick
        self.plan[PL.ACTIVE] = 1.0
        reference_at(self.prog, 0.0, self.prog_out)
        self.ref[:] = self.prog_out[:N_REF]
        bumpless(self.cs, int(run_law), self.g, self.m, self.y, self.ref)
        self.controller = idx
        self.runs.start_plan(self.writer, self._text(slot), self.controller, self.g)
        load_kg, load_at = float(prog[Prog.LOAD_KG]), float(prog[Prog.LOAD_AT])
        self._load_due = None
        if load_kg > 0.0 and load_at <= 0.0:
            self.attach_load(load_kg)
        elif load_kg > 0.0:
            self._load_due = (load_kg, load_at)
        return Reason.NONE

    def finish_plan(self, status: shm.PlanStatus, end_run: bool = True) -> None:
        """End the plan: undo its clamp and load, hold a safe reference, restore the preset's gains.

        end_run=False leaves its run open (close() ends it after the safe-stop ramp).
        """
        assert self.writer is not None
        self.plan[PL.ACTIVE] = 0.0
        self.plan[PL.DONE] = 0.0
        self.runs.end_plan(self.writer, status, end_run)
        self._load_due = None
        if np.isfinite(self.prog[Prog.CLAMP]) and self.caps.clamp is not None:
            self.caps.clamp.clamp(None)
            self.supcfg[Q.CLAMPED] = 0.0
        if self.load_kg > 0.0 and self.prog[Prog.LOAD_KG] > 0.0:
            self.attach_load(0.0)
        # A completed step plan holds its last target; anything else holds where the joint is.
        if status == shm.PlanStatus.COMPLETED and self.prog[Prog.KIND] == ProgKind.ANGLE_STEPS:
            self.ref[1:] = 0.0
        else:
            self._hold_here()
        if self.cs[C.FAULT] == 0.0:
            self.switch(self.controller, None)
        self.publish_gains()


__all__ = ["ControlLoop", "DriverError"]
