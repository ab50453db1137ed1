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
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from app.channels import N_CHANNELS, TICK_HZ
from app.control.compiled import bumpless, reset_fault, trip
from app.control.gains import PRESETS, model_vector
from app.control.laws import LAW_NAMES, LAWS
from app.control.layout import FAULT_NAMES, N_REF, C, Fault, Law, M, R
from app.experiments.program import (
    MAX_LOAD_KG,
    N_PROGRAM_OUT,
    PROGRAM_LEN,
    Prog,
    ProgKind,
    path_columns,
    path_joint,
    plan_gains,
    reference_at,
    set_path_start,
)
from app.names import PRESET_NAMES
from app.rt import fastloop, lifeline, locks, shm, trips
from app.rt.commands import REASON_TEXT, Reason
from app.rt.core import PL, new_plan_state, rt_tick
from app.rt.dispatch import handle_commands
from app.rt.fastloop import LF, LI, Ev, scratch_tick
from app.rt.joints import JointSpec, LiveJoint, rig_arrays
from app.rt.runbook import RunBook
from app.rt.safety import Q, reset_supervisor, supervisor_config
from drivers.native import orphaned, signalled
from drivers.params import JointParams
from drivers.protocol import (
    FaultKind,
    Hardware,
    RunsCompiledLink,
    Status,
    capabilities,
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


class CompiledPlants(NamedTuple):
    """Every joint's simulated plant, as app.rt.fastloop.run_sim takes them: one entry per joint."""

    xs: tuple[np.ndarray, ...]
    pps: tuple[np.ndarray, ...]
    noises: tuple[np.ndarray, ...]
    rngs: tuple[np.random.Generator, ...]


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
        hw: Hardware | Sequence[JointSpec],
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
        rig_doc: dict[str, Any] | None = None,
    ) -> None:
        """One Hardware (the one-joint testbed: `model`, `calibration`, `angle_limit_rad` are its
        joint's), or a rig's joints (JointSpec each: its driver, model, calibration and limit);
        `rig_doc` is the rig's description as its file says it (run files record it)."""
        specs = list(hw) if isinstance(hw, Sequence) else [JointSpec("", hw, model, calibration, angle_limit_rad)]
        if not specs:
            raise ValueError("joints: a rig has one joint at least")
        self.hw = specs[0].hw  # the rig's first driver: what names the driver in logs and the layout
        self.drivers = [s.hw for s in specs]
        simulated = all(d.simulated for d in self.drivers)
        if speed != 1.0 and not simulated:
            raise ValueError("speed: only the simulator runs faster than real time")
        self.name = name
        self.speed = speed
        self.dt = 1.0 / TICK_HZ
        self.period_ns = 0 if speed == 0.0 else round(1e9 * self.dt / speed)
        self.margin_us = margin_us  # None: the spin for the priority open() gets (drivers.realtime.spin_us)
        self.margin_ns = round((margin_us if margin_us is not None else spin_us(RealtimeSetup())) * 1e3)
        models = [s.model or JointParams() for s in specs]
        # Missing packets trip after 10 ms, or after the link's own timeout if it allows more.
        link = capabilities(self.hw).link_timeout
        link_timeout_s = link.timeout_s if link is not None else 0.0
        self.arrays = rig_arrays(specs, models, controller, max(0.01, float(link_timeout_s)))
        self.joints = [LiveJoint(i, s, models[i], self.arrays, controller, simulated) for i, s in enumerate(specs)]
        self.rig_doc = rig_doc
        j0 = self.joints[0]
        self.caps = j0.caps  # the first joint's driver's features (the rig's link: its timeout, counters)
        # The first joint's rows: a one-joint loop's vectors, as the one-joint code and tests name them.
        self.cs, self.g, self.m, self.y, self.ref = j0.cs, j0.g, j0.m, j0.y, j0.ref
        self.frame, self.sup, self.supcfg = j0.frame, j0.sup, j0.supcfg
        self.prog = np.zeros(PROGRAM_LEN)
        self.plan = new_plan_state()
        self.prog_out = np.zeros(N_PROGRAM_OUT)
        self.sample = np.zeros((len(specs), N_CHANNELS))  # the tick's sample: a row per joint
        self.sample_row = self.sample.reshape(-1)  # ...and as the ring's row (a view)
        a = self.arrays
        self.tv = fastloop.Tick(a.cs, a.g, a.m, a.y, a.ref, a.frame, a.sup, a.supcfg, self.prog, self.plan,
                                new_plan_state(), self.prog_out, self.sample, self.sample_row, a.inertia, a.status,
                                a.dp, a.column)  # fmt: skip
        # The loop's counters and deadlines (LI) and its floats (LF): shared with the compiled loop.
        self.li, self.lf = fastloop.new_loop_vectors(self.period_ns, self.margin_ns, self.dt)
        self.hists = fastloop.new_histograms()
        self.hist_late = self.hists[fastloop.H_LATE]
        self.hist_compute = self.hists[fastloop.H_COMPUTE]
        self.hist_period = self.hists[fastloop.H_PERIOD]
        self.hist_publish = self.hists[fastloop.H_PUBLISH]
        self.hist_service = self.hists[fastloop.H_SERVICE]
        self.hist_rtt = self.hists[fastloop.H_RTT]
        self.runs = RunBook()  # the plan's and the recording's runs (app.rt.runbook)
        self.rt = RealtimeSetup()
        self._stop = False
        self.rig = rig  # the device this loop drives (app.rt.locks.rig_of), held for its lifetime
        self.parent_pid: int | None = None  # a supervisor to stop with (app.rt.lifeline)
        self._locks: list[locks.Lock] = []
        self._logs = contextlib.ExitStack()  # in real time, the log's writer off the loop's thread
        self.recorder_give_up_ns = round(recorder_give_up_s * 1e9)  # a dead recorder's cursor: waited this long
        self.recorder_stuck_ns = round(recorder_stuck_s * 1e9)  # a live one's: this long (it may be writing a file)
        self._state_buf = np.zeros(shm.N_STATE + len(specs) * shm.N_JOINT_STATE)
        self._stats_buf = np.zeros(shm.N_STATS)
        self.writer: shm.SegmentWriter | None = None
        self._load_kg_due = 0.0  # a pending load's mass (due at plan time lf[LOAD_AT])
        self._wake_w: int | None = None  # the signal wake-up pipe's write end while run() runs
        self._configured = False  # the drivers configured (run() brings them up: see open)
        self._active = False  # ...and activated
        self._described: tuple[int, float] = (0, 0.0)  # the trip last described (_describe_trip)

    # -- the counters the compiled loop keeps (LI, LF) ------------------------------------

    # Words of the loop vector the compiled loop keeps.
    ticks = VectorWord(LI.K, "li")
    overruns = VectorWord(LI.OVERRUNS, "li")
    missed_outer = VectorWord(LI.MISSED_OUTER, "li")
    cmd_done = VectorWord(LI.CMD_DONE, "li")
    plan_joint = VectorWord(LI.PLAN_JOINT, "li")  # the joint the plan's run is of
    _stale_cursor = VectorWord(LI.STALE_CURSOR, "li")  # a recorder cursor given up on (a dead one is not waited for)

    # -- the first joint's, as a one-joint loop's ---------------------------------------------

    @property
    def model(self) -> JointParams:
        return self.joints[0].model

    @property
    def calibration(self) -> str | None:
        return self.joints[0].calibration

    @property
    def gains(self) -> dict[str, np.ndarray]:
        return self.joints[0].gains

    @property
    def controller(self) -> int:
        return self.joints[0].controller

    @property
    def load_kg(self) -> float:
        return self.joints[0].load_kg

    @property
    def inertia_kgm2(self) -> float:
        """What the samples record as the first joint's inertia."""
        return self.joints[0].inertia_kgm2

    def joint(self, index: int) -> LiveJoint:
        return self.joints[index]

    @property
    def _load_due(self) -> tuple[float, float] | None:
        """(kg, plan time) of a pending load (on the plan's joint)."""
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
        extra: dict[str, Any] = {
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
        if self.rig_doc is not None:
            extra["rig"] = self.rig_doc
        self.writer = shm.SegmentWriter(self.name, extra, joints=tuple(j.name for j in self.joints))
        self.publish_plant()
        self.publish_model()
        self.publish_gains()
        self.publish_state(0.0)

    def _bring_up(self) -> None:
        """Configure and activate every joint's driver, back to back, right before the first tick
        (see open). DriverError if one refuses (a device that does not answer): one line, naming it."""
        self._configured = True  # from the first configure on, close() releases them all
        for jt in self.joints:
            if jt.hw.configure() != Status.OK:
                raise DriverError(f"driver {jt.hw.name}: {self._driver_fault_text(jt, 'configure')}")
        self._read_inertia()
        for jt in self.joints:
            if jt.hw.activate() != Status.OK:
                raise DriverError(f"driver {jt.hw.name}: {self._driver_fault_text(jt, 'activate')}")
        self._active = True

    @staticmethod
    def _driver_fault_text(jt: LiveJoint, step: str) -> str:
        """Why a driver's configure or activate failed, in its own words where it has them."""
        explains = jt.caps.explains
        return explains.fault_detail if explains is not None else f"{step} failed"

    def _warm_up(self) -> None:
        """Call every compiled function once on scratch copies: no JIT or cache load in a tick."""
        cs, sup = self.cs.copy(), self.sup.copy()
        y, ref, plan = self.y.copy(), self.ref.copy(), self.plan.copy()
        plan[PL.ACTIVE] = 1.0
        frame = np.zeros_like(self.frame)
        for status in (0, 1, 2):
            rt_tick(cs, self.g.copy(), self.m, y, ref, frame, status, sup, self.supcfg, self.prog, plan,
                    self.prog_out.copy(), 0.0, self.dt, self.model.J, self.sample[:1].copy(), 0)  # fmt: skip
        bumpless(cs, int(Law.PID), self.g.copy(), self.m, y, ref)
        trip(cs, int(Fault.ESTOP), 0.0)
        reference_at(self.prog, 0.0, self.prog_out.copy(), 0)
        self._warm_up_loop()

    def _warm_up_loop(self) -> None:
        """Every piece of the compiled loop once, on a scratch ring and scratch vectors."""
        li, lf = fastloop.new_loop_vectors(self.period_ns, 0, self.dt)
        hists = fastloop.new_histograms()
        header = np.zeros(shm.N_HEADER_WORDS, dtype=np.int64)
        ring_seq, ring = np.zeros(4), np.zeros((4, self.sample_row.size))
        state, stats = np.zeros(self._state_buf.size), np.zeros(shm.N_STATS)
        li[LI.N_END] = 2
        seg = fastloop.Seg(header, ring_seq, ring, state, state.copy(), stats, stats.copy(), hists)
        tv = scratch_tick(self.tv)
        fastloop.tick_wait(li)
        fastloop.tick_end(li, lf, tv, seg)
        fastloop.tick_done(li, hists, stats)
        fastloop.end_startup(li, hists, stats)
        signalled(-1)
        orphaned(0)
        fastloop.recorder_behind(li, header, 4)
        fastloop.publish_state(state, state.copy(), 0.0, tv, li)
        fastloop.publish_stats(stats, stats.copy(), li, hists)
        fastloop.control(li, tv, 0.0, self.dt)
        fastloop.spread_trip(li, tv.cs, 0.0)
        plants = self._compiled_plants()
        if plants is not None:
            li[LI.K] = 0
            xs, pps, noises, _ = plants
            fastloop.run_sim(li, lf, tv, tuple(x.copy() for x in xs), tuple(p.copy() for p in pps),
                             tuple(z.copy() for z in noises), tuple(np.random.default_rng(0) for _ in xs),
                             seg)  # fmt: skip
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
        self.arrays.cs[:, C.LAW] = float(Law.OFF)  # every joint ramps to its safe state
        t = self.ticks * self.dt
        deadline = time.perf_counter_ns()
        for _ in range(int(TICK_HZ)):  # at most 1 s of ramp at the off rate
            if not self.arrays.cs[:, C.DP].any():  # every joint at Δp 0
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
        if self._configured:  # activated, or configured and then refused: the devices are released either way
            for d in self.drivers:
                d.deactivate()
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
            if self._compiled_plants() is not None:
                self._run_compiled()
            elif caps.compiled_link is not None and len(self.joints) == 1:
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
        return self.tv

    def _compiled_plants(self) -> CompiledPlants | None:
        """Every joint's simulated plant as it is now, for the compiled loop (configure and
        update_params replace its arrays): (states, parameters, noise blocks, generators), or
        None unless every joint's driver runs compiled (the simulator's own read and write)."""
        plants = []
        for jt in self.joints:
            driver = jt.caps.compiled
            plant = driver.compiled_plant() if driver is not None else None
            if plant is None:
                return None
            plants.append(plant)
        return CompiledPlants(tuple(p.x for p in plants), tuple(p.pp for p in plants),
                              tuple(p.noise for p in plants), tuple(p.rng for p in plants))  # fmt: skip

    def _segment(self) -> fastloop.Seg:
        """What a tick publishes to: the segment's ring and records, their buffers, the histograms."""
        w = self.writer
        assert w is not None
        return fastloop.Seg(w.header, w.ring_seq, w.ring, w.state, self._state_buf, w.stats, self._stats_buf,
                            self.hists)  # fmt: skip

    def _run_compiled(self) -> None:
        """The simulator: the whole loop in machine code, every joint's plant in it, Python only
        for the events it returns. The joints draw their noise alike: one cursor, the first's."""
        li, tv, seg = self.li, self._tick_vectors(), self._segment()
        drivers = [jt.caps.compiled for jt in self.joints]
        while not self._stop:
            plants = self._compiled_plants()  # afresh: configure and update_params replace their arrays
            assert plants is not None
            li[LI.NOISE_K] = drivers[0].noise_k  # type: ignore[union-attr]
            ev = fastloop.run_sim(li, self.lf, tv, *plants, seg)
            for d in drivers:
                d.noise_k = int(li[LI.NOISE_K])  # type: ignore[union-attr]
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
            self.attach_load(due[0], self.plan_joint)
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
        """One tick through the drivers' Python read and write: each joint's, then the compiled
        control of them all, then each joint's command."""
        status, dp = self.arrays.status, self.arrays.dp
        for jt in self.joints:
            st = int(jt.hw.read(t, self.dt, jt.frame))
            status[jt.index] = st
            if st == _ERROR:
                self._driver_fault(jt, t)
        fastloop.control(self.li, self.tv, t, self.dt)
        for jt in self.joints:
            if jt.hw.write(t, self.dt, float(dp[jt.index])) == _ERROR:
                self._latch_words(jt)
                trip(jt.cs, int(Fault.DRIVER), t)
        fastloop.spread_trip(self.li, self.arrays.cs, t)

    def _describe_trip(self) -> None:
        """Say once what the latched trip is (shm.DOC_TRIP, and a warning in the log): the cause,
        its threshold, the joint it latched on (a rig's), and the driver's own words for a trip its
        ERROR caused, as they were when it latched. Never stops the loop: a description that fails
        is logged."""
        fault, t = int(self.cs[C.FAULT]), float(self.cs[C.FAULT_T])
        if (fault, t) == self._described:
            return
        self._described = (fault, t)
        try:
            jt = self.joints[max(0, int(self.li[LI.TRIP_JOINT]))]
            text = trips.describe(fault, jt.m, jt.supcfg, self._driver_words(jt, fault), self.hw.simulated)
            if len(self.joints) > 1 and fault != Fault.ESTOP:
                text = f"joint {jt.name}: {text}"
            if self.writer is not None:
                self.writer.write_doc(shm.DOC_TRIP, trips.encode(fault, t, text))
            log.warning("tripped: %s", trips.sentence(fault, t, text))
        except Exception:
            log.exception("tripped (%s at %.3f s): its description failed", fault, t)

    def _driver_words(self, jt: LiveJoint, fault: int) -> str | None:
        """The driver's account of the failure the latched trip came from (None: not a driver's).

        Its words kept at the latch when its ERROR latched the trip; else, when the loop's own check
        latched it (no fresh reading for the timeout, noticed a tick before the link said so), the
        driver's present fault if it is of that trip's kind (a link that timed out: a sensor timeout).
        """
        explains, reports = jt.caps.explains, jt.caps.faults
        code = int(self.li[LI.TRIP_LINK_FAULT])
        if code > 0 and explains is not None:  # the compiled link's record, kept at the latch
            return explains.fault_text(code - 1)
        if jt.latched_detail:  # a Python driver's words, taken at the latch
            return jt.latched_detail
        if explains is not None and reports is not None:
            kind = reports.fault_kind
            if kind != FaultKind.NONE and int(TRIP_FOR[kind]) == fault:
                return explains.fault_detail
        return None

    def _driver_fault(self, jt: LiveJoint, t: float) -> None:
        """Name a driver's ERROR by the kind it reports: a link that timed out is a sensor timeout."""
        kind = jt.caps.faults.fault_kind if jt.caps.faults is not None else FaultKind.DEVICE
        self._latch_words(jt)
        trip(jt.cs, int(TRIP_FOR[kind]), t)

    def _latch_words(self, jt: LiveJoint) -> None:
        """A Python driver's ERROR about to trip: keep its words if this latches the trip."""
        if not self.arrays.cs[:, C.FAULT].any() and jt.caps.explains is not None:
            jt.latched_detail = jt.caps.explains.fault_detail

    def _read_inertia(self) -> None:
        """Each joint's inertia as its driver now has it (the model's J if it cannot tell)."""
        for jt in self.joints:
            jt.read_inertia()

    # -- publication ---------------------------------------------------------------------

    def publish_state(self, t: float) -> None:
        """The state record: Python's fields here, the tick's own (fastloop.STATE_DYNAMIC,
        JOINT_DYNAMIC) by the compiled code, which also republishes it at 200 Hz from this buffer."""
        assert self.writer is not None
        v = self._state_buf
        st = shm.ST
        self.runs.publish(v)
        j0 = self.joints[0]
        v[st["controller"]] = j0.controller
        v[st["load_kg"]] = j0.load_kg
        v[st["cmd_done"]] = self.cmd_done
        v[st["speed"]] = self.speed
        v[st["simulated"]] = float(self.hw.simulated)
        v[st["dp_max_kgcm2"]] = j0.model.dp_max
        v[st["angle_limit_rad"]] = j0.m[M.PHIMAX]
        for jt in self.joints:
            v[shm.joint_state_at(jt.index, "controller")] = jt.controller
            v[shm.joint_state_at(jt.index, "load_kg")] = jt.load_kg
            v[shm.joint_state_at(jt.index, "dp_max_kgcm2")] = jt.model.dp_max
            v[shm.joint_state_at(jt.index, "angle_limit_rad")] = jt.m[M.PHIMAX]
        fastloop.publish_state(self.writer.state, v, t, self.tv, self.li)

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
        return self.cs[C.FAULT] != 0.0  # a trip on any joint trips them all (fastloop.spread_trip)

    def trip(self, fault: Fault, t: float) -> None:
        """Latch a trip on every joint (the safe state until a reset)."""
        for jt in self.joints:
            trip(jt.cs, int(fault), t)

    def reset_trip(self) -> None:
        """Clear the latched trip: every joint's supervisor afresh, its controller off, holding
        where it is."""
        self.li[LI.TRIP_TOLD] = 0  # a trip right after this reset is a new one to describe
        self.li[LI.TRIP_LINK_FAULT] = 0
        self.li[LI.TRIP_JOINT] = -1
        for jt in self.joints:
            reset_fault(jt.cs)
            jt.latched_detail = None
            reset_supervisor(jt.sup)
            jt.controller = PRESET_NAMES.index("off")
            jt.hold_here()

    def hold(self, angle_rad: float, joint: int = 0) -> None:
        """A new set-point: the joint holds this angle (no torque reference)."""
        self.joints[joint].hold(angle_rad)

    def set_torque_reference(self, torque_nm: float, joint: int = 0) -> None:
        self.joints[joint].ref[R.TORQUE] = torque_nm

    def record(self, on: bool, slot: int) -> None:
        """Start or stop a free recording of every joint (its metadata: the slot's text)."""
        assert self.writer is not None
        j0 = self.joints[0]
        self.runs.record(self.writer, on, self._text(slot), j0.controller, j0.g)

    def publish_gains(self) -> None:
        """Every joint's presets' gains and its active ones, for readers (GET /api/controller)."""
        assert self.writer is not None
        for jt in self.joints:
            self.writer.write_gains(jt.g, [jt.gains[n] for n in PRESET_NAMES], joint=jt.index)

    def publish_plant(self) -> None:
        """The drivers' parameters as JSON (what a run file records as its plant): the first
        joint's at the top, as a one-joint reader takes them, and a rig's every joint's."""
        assert self.writer is not None
        docs = [self._plant_doc(jt) for jt in self.joints]
        doc: dict[str, Any] = dict(docs[0])
        if len(docs) > 1:
            doc["joints"] = docs
        self.writer.write_doc(shm.DOC_PLANT, json.dumps(doc).encode())

    @staticmethod
    def _plant_doc(jt: LiveJoint) -> dict[str, Any]:
        plant = jt.caps.plant
        params = plant.params.model_dump() if plant is not None else {}
        return {"joint": jt.name, "driver": jt.hw.name, "params": params, "load_kg": jt.load_kg}

    def _text(self, slot: int) -> np.ndarray:
        """A mailbox slot's text (its bytes up to the first NUL): a run's metadata, a model's JSON."""
        assert self.writer is not None
        text = self.writer.mailbox_text[slot]
        return text[: int(np.argmin(text))] if text[-1] == 0 else text

    def publish_model(self) -> None:
        """The controller-side models in force and their calibration profiles (the gate and the
        recorder read them): the first joint's at the top, a rig's every joint's under "joints"."""
        assert self.writer is not None
        docs = [{"joint": jt.name, "model": jt.model.model_dump(), "calibration": jt.calibration} for jt in self.joints]
        doc: dict[str, Any] = {"model": docs[0]["model"], "calibration": docs[0]["calibration"]}
        if len(docs) > 1:
            doc["joints"] = docs
        self.writer.write_doc(shm.DOC_MODEL, json.dumps(doc).encode())

    def set_model(self, slot: int, joint: int = 0) -> Reason:
        """Put a controller-side model in force on a joint (a calibration profile's): while no plan
        runs and its active law does not run on the model, and with its geometry (its joint limits)."""
        assert self.writer is not None
        jt = self.joints[joint]
        try:
            doc = json.loads(bytes(self._text(slot)).decode())
            model = JointParams.model_validate(doc["model"])
            calibration = doc.get("calibration")
        except (ValueError, KeyError, TypeError):  # ValidationError and JSONDecodeError are ValueErrors
            return Reason.INVALID_VALUE
        if calibration is not None and (not isinstance(calibration, str) or len(calibration) > 128):
            return Reason.INVALID_VALUE
        if model.angle_limit_rad != jt.model.angle_limit_rad or model.p0 != jt.model.p0:
            return Reason.INVALID_VALUE  # another rig's geometry: the published limits would be wrong
        if LAWS[Law(int(jt.cs[C.LAW]))].uses_model:
            return Reason.MODEL_IN_USE
        jt.model = model
        jt.calibration = calibration
        jt.m[:] = model_vector(model, limit_rad=jt.angle_limit_rad)  # in place: the compiled tick holds it
        fresh = supervisor_config(model)
        jt.supcfg[Q.P_MAX], jt.supcfg[Q.DP_MAX] = fresh[Q.P_MAX], fresh[Q.DP_MAX]
        jt.read_inertia()
        self.publish_model()
        return Reason.NONE

    def switch(self, idx: int, payload: np.ndarray | None, joint: int = 0) -> None:
        """Bumpless switch (or retune) of a joint to preset idx, optionally with gain overrides."""
        self.joints[joint].switch(idx, payload)

    def attach_load(self, mass_kg: float, joint: int = 0) -> Reason:
        """Hang a load on a simulated joint (0: none)."""
        jt = self.joints[joint]
        load = jt.caps.load
        if load is None:
            return Reason.NOT_SIMULATOR
        if not (math.isfinite(mass_kg) and 0.0 <= mass_kg <= MAX_LOAD_KG):
            return Reason.INVALID_VALUE
        load.attach_load(mass_kg)
        jt.load_kg = mass_kg
        jt.read_inertia()
        return Reason.NONE

    def change_plant(self, t_c: float, hysteresis: float, joint: int = 0) -> Reason:
        """Change a simulated joint's PCU time constant and hysteresis (NaN: unchanged)."""
        jt = self.joints[joint]
        params = jt.caps.params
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
        jt.read_inertia()
        self.publish_plant()
        return Reason.NONE

    def start_plan(self, idx: int, prog: np.ndarray, overrides: np.ndarray, slot: int, t: float,
                   joint: int = 0) -> Reason:  # fmt: skip
        """Run a checked program (app.rt.dispatch.program_reason) on a joint with preset idx and its
        gain overrides: plan time 0 is the next tick, bumpless, its run entered; the other joints
        hold their references under their own controllers. A path over several joints drives each
        of its columns' joints alike (each from where it holds now), its run being `joint`'s."""
        assert self.writer is not None
        jt = self.joints[joint]
        name = PRESET_NAMES[idx]
        driven = [path_joint(prog, c) for c in range(path_columns(prog))] or [joint]
        plans = []
        for j in driven:
            g = self.joints[j].preset_gains(name, overrides)
            try:
                plans.append((self.joints[j], g, plan_gains(prog, PRESETS[name].law, g)))
            except ValueError:
                return Reason.NO_TORQUE_LOOP
        self.prog[:] = prog
        self.plan_joint = joint
        clamp = jt.caps.clamp if math.isfinite(prog[Prog.CLAMP]) else None
        if clamp is not None:
            clamp.clamp(float(prog[Prog.CLAMP]))
            jt.supcfg[Q.CLAMPED] = 1.0
        self.plan[:] = 0.0
        self.plan[PL.T0] = t + self.dt  # plan time 0 is the next tick
        self.plan[PL.ACTIVE] = 1.0
        for c, (dj, g, run_law) in enumerate(plans):
            if dj.cs[C.LAW] == Law.OFF:  # off, its reference is where it was left: hold where it is now
                dj.hold_here()
            if path_columns(prog):  # its first segment leaves the joint from where it holds
                set_path_start(self.prog, c, float(dj.ref[R.ANGLE]))
            self.arrays.column[dj.index] = c
            dj.g[:] = g
            reference_at(self.prog, 0.0, self.prog_out, c)
            dj.ref[:] = self.prog_out[:N_REF]
            bumpless(dj.cs, int(run_law), dj.g, dj.m, dj.y, dj.ref)
            dj.controller = idx
        self.runs.start_plan(self.writer, self._text(slot), jt.controller, jt.g, joint)
        load_kg, load_at = float(prog[Prog.LOAD_KG]), float(prog[Prog.LOAD_AT])
        self._load_due = None
        if load_kg > 0.0 and load_at <= 0.0:
            self.attach_load(load_kg, joint)
        elif load_kg > 0.0:
            self._load_due = (load_kg, load_at)
        return Reason.NONE

    def finish_plan(self, status: shm.PlanStatus, end_run: bool = True) -> None:
        """End the plan: undo its clamp and load, its joint holds a safe reference, its preset's
        gains restored.

        end_run=False leaves its run open (close() ends it after the safe-stop ramp).
        """
        assert self.writer is not None
        jt = self.joints[self.plan_joint]
        driven = [self.joints[j] for j in np.flatnonzero(self.arrays.column >= 0)] or [jt]
        self.arrays.column[:] = -1
        self.plan[PL.ACTIVE] = 0.0
        self.plan[PL.DONE] = 0.0
        self.runs.end_plan(self.writer, status, end_run)
        self._load_due = None
        if np.isfinite(self.prog[Prog.CLAMP]) and jt.caps.clamp is not None:
            jt.caps.clamp.clamp(None)
            jt.supcfg[Q.CLAMPED] = 0.0
        if jt.load_kg > 0.0 and self.prog[Prog.LOAD_KG] > 0.0:
            self.attach_load(0.0, jt.index)
        # A completed step plan or path holds its last target; anything else holds where the joint is.
        holds_target = self.prog[Prog.KIND] in (ProgKind.ANGLE_STEPS, ProgKind.ANGLE_PATH)
        for dj in driven:
            if status == shm.PlanStatus.COMPLETED and holds_target:
                dj.ref[1:] = 0.0
            else:
                dj.hold_here()
            if dj.cs[C.FAULT] == 0.0:
                dj.switch(dj.controller, None)
        self.publish_gains()


__all__ = ["ControlLoop", "DriverError"]
