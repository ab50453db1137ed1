"""The compiled loop: the simulator's ticks run in machine code, the same as the interpreted path,
with Python entered only for events, and statistics that keep start-up apart."""

from __future__ import annotations

import os
import signal
import threading
import time
import uuid
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from app.channels import CH
from app.control.layout import C, Fault, Law
from app.experiments.plans import LoadPlan, SinePlan
from app.rt import fastloop, shm
from app.rt.client import ControlClient
from app.rt.loop import ControlLoop
from app.rt.safety import Q
from drivers.native import now_ns, wait_until
from drivers.protocol import S, SensorFrame, Status
from drivers.sim.driver import SimHardware
from drivers.testbed import LinkFault, TestbedHardware
from drivers.testbed.process import EmulatorProcess


class PythonSim(SimHardware):
    """The same simulator with its read in Python: the loop must take the interpreted path."""

    def read(self, t_s: float, period_s: float, out: SensorFrame) -> Status:
        return super().read(t_s, period_s, out)


def _loop(hw: SimHardware, speed: float = 0.0) -> tuple[ControlLoop, ControlClient]:
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    loop = ControlLoop(hw, name=name, speed=speed)
    loop.open()
    return loop, ControlClient(name)


def _samples(loop: ControlLoop, client: ControlClient, plan, seconds: float) -> np.ndarray:
    """The plant's PCU slowed first (update_params gives the simulator new arrays), then the plan
    for `seconds` of loop time; every sample since the start."""
    changed = client.send(*client.plant_command(T_C=0.2))
    loop.run(duration_s=0.1)
    assert client.wait(changed, 0.1).applied
    seq = client.send(*client.plan_command(plan, "pi-mbpi"))
    loop.run(duration_s=seconds)
    assert client.wait(seq, 0.1).applied
    st = client.state()
    assert st["plan_status"] == shm.PlanStatus.COMPLETED and st["plan_end_index"] == st["plan_start_index"] + 3000
    reader = shm.SegmentReader(client.name)
    reader.next_index = 0
    rows, _, lost = reader.read_new()
    reader.close()
    assert lost == 0
    return rows


def test_the_compiled_loop_runs_the_simulator_sample_for_sample_as_the_interpreted_path() -> None:
    """Same seed, same plan (steps with a load attached mid-way, the plant changed before): every
    channel of every sample equal, so the compiled read, tick, write, noise stream and events are
    the interpreted ones."""
    plan = LoadPlan(duration_s=1.5, attach_at_s=0.5)
    runs = []
    for hw in (SimHardware(seed=3), PythonSim(seed=3)):
        loop, client = _loop(hw)
        assert (loop.caps.compiled is not None) == (type(hw) is SimHardware)
        try:
            runs.append(_samples(loop, client, plan, 2.0))
        finally:
            client.close()
            loop.close()
    compiled, interpreted = runs
    assert compiled.shape == interpreted.shape and compiled.shape[0] == 4200
    np.testing.assert_array_equal(compiled, interpreted)
    assert np.ptp(compiled[:, CH["angle_rad"]]) > 0.1  # the joint moved
    inertia = compiled[:, CH["inertia_kgm2"]]  # the load came on at plan time 0.5 s and went with the plan
    assert inertia[1400] > 3 * inertia[0] and inertia[-1] == inertia[0]


def test_the_compiled_loop_enters_python_only_for_events(monkeypatch: pytest.MonkeyPatch) -> None:
    """Idle, the loop never returns to Python before its end; a command costs one return, and so
    does a signal (its Python handler then runs: SIGTERM stops the loop)."""
    loop, client = _loop(SimHardware(seed=1))
    returns: list[int] = []
    real = fastloop.run_sim

    def counted(*args: object) -> int:
        ev = real(*args)
        returns.append(ev)
        return ev

    monkeypatch.setattr(fastloop, "run_sim", counted)
    try:
        loop.run(duration_s=1.0)  # 2000 ticks
        assert returns == [fastloop.Ev.END] and loop.ticks == 2000
        assert client.seg.read_stats()["ticks"] == 2000  # the statistics published all along, compiled
        returns.clear()
        client.send(*client.setpoint_command(0.1))
        loop.run(duration_s=0.05)
        assert returns == [fastloop.Ev.COMMAND, fastloop.Ev.END] and client.state()["reference_rad"] == 0.1
        st = client.seg.read_stats()  # Python's time for it is service, published apart from compute
        assert st["service_count"] == 1 and st["service_max_us"] > 0.0
        returns.clear()
        timers: list[threading.Timer] = []

        def signalled_inside(*args: object) -> int:  # SIGTERM while the compiled loop runs
            timers.append(threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGTERM)))
            timers[-1].start()
            return counted(*args)

        monkeypatch.setattr(fastloop, "run_sim", signalled_inside)
        k0 = loop.ticks
        loop.run(duration_s=3600.0)  # an hour of loop time: SIGTERM stops it long before
        timers[0].join()
        assert returns == [fastloop.Ev.SIGNAL] and loop._stop and loop.ticks - k0 < 3600 * 2000
    finally:
        client.close()
        loop.close()


def test_a_trip_during_a_plan_ends_it_on_the_compiled_path() -> None:
    """A trip inside the compiled tick (the supervisor's pressure limit) comes back to Python as
    the plan's event: the plan is aborted, and the state says so."""
    loop, client = _loop(SimHardware(seed=1))
    try:
        seq = client.send(*client.plan_command(SinePlan(duration_s=5.0), "pi-mbpi"))
        loop.run(duration_s=0.1)
        assert client.wait(seq, 0.1).applied
        loop.supcfg[Q.P_MAX] = 0.1  # in place, as the loop holds it: every pressure is now too high
        loop.run(duration_s=0.1)
        st = client.state()
        assert st["plan_status"] == shm.PlanStatus.ABORTED and st["fault"] != 0.0 and st["plan_active"] == 0.0
    finally:
        client.close()
        loop.close()


class StallingSim(PythonSim):
    """One read, at loop time 0.5 s (start-up), takes 20 ms."""

    def read(self, t_s: float, period_s: float, out: SensorFrame) -> Status:
        if t_s == 0.5:
            time.sleep(0.02)
        return super().read(t_s, period_s, out)


def test_start_up_is_published_apart_from_steady_state() -> None:
    """The first STARTUP_TICKS count as start-up: their worst is kept in startup_*, and the
    histograms and counters then start afresh, so a published maximum is steady state's."""
    loop, client = _loop(StallingSim(seed=1))
    try:
        loop.run(duration_s=1.0)
        st = client.seg.read_stats()
        assert st["steady"] == 0.0 and st["ticks"] == 2000 and st["compute_max_us"] >= 20_000.0
        loop.run(duration_s=1.5)
        st = client.seg.read_stats()
        assert st["steady"] == 1.0 and st["startup_ticks"] == fastloop.STARTUP_TICKS
        assert st["startup_compute_max_us"] >= 20_000.0
        assert st["compute_max_us"] < 20_000.0  # steady state's maximum, not start-up's
        assert loop.hist_compute[0] == loop.ticks - fastloop.STARTUP_TICKS  # counted afresh
    finally:
        client.close()
        loop.close()


def test_the_native_clock_is_pythons_monotonic_clock_and_waits_to_its_deadline() -> None:
    before = time.perf_counter_ns()
    mid = now_ns()
    after = time.perf_counter_ns()
    assert before <= mid <= after
    for margin_ns in (0, 200_000):
        deadline = time.perf_counter_ns() + 2_000_000
        wake = wait_until(deadline, margin_ns)
        assert wake >= deadline and time.perf_counter_ns() >= deadline
    assert wait_until(0, 0) >= 0  # a deadline in the past returns at once


def test_a_stop_requested_from_another_thread_reaches_the_compiled_loop() -> None:
    """request_stop() from code (not a signal) writes the wake-up byte the compiled loop reads."""
    loop, client = _loop(SimHardware(seed=1))
    try:
        timer = threading.Timer(0.2, loop.request_stop)
        timer.start()
        loop.run(duration_s=3600.0)  # an hour of loop time at speed 0: ~20 s if never stopped
        timer.join()
        # It ended because it was asked to, long before its hour (what it did, not how long this
        # machine took: a loaded one once needed 6 s to run the timer's thread at all).
        assert loop._stop and loop.ticks < 3600 * 2000 // 2
    finally:
        client.close()
        loop.close()


# -- the testbed's link, compiled ----------------------------------------------------------------


@pytest.fixture
def emulator() -> Iterator[Callable[..., tuple[str, int]]]:
    """start(*options): the testbed emulator as a subprocess on a free loopback port; its address."""
    procs: list[EmulatorProcess] = []

    def start(*options: str) -> tuple[str, int]:
        procs.append(EmulatorProcess("--duration", "60", *options))
        host, _, port = procs[-1].addr.rpartition(":")
        return (host, int(port))

    yield start
    for p in procs:
        p.kill()


@pytest.mark.serial  # how many reads find a fresh datagram is the machine's timing: alone, not beside a worker
def test_the_compiled_loop_runs_the_testbed_link_without_python(
    emulator: Callable[..., tuple[str, int]], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Over the emulator the whole loop, the link's I/O included, is machine code: one return (its
    end) in 2000 ticks, one command sent per tick, and the link's counters published by it."""
    hw = TestbedHardware(emulator(), timeout_s=0.1)
    loop, client = _loop(hw, speed=1.0)
    returns: list[int] = []
    real = fastloop.run_link

    def counted(*args: object) -> int:
        returns.append(real(*args))
        return returns[-1]

    monkeypatch.setattr(fastloop, "run_link", counted)
    try:
        loop.run(duration_s=1.0)
        link = hw.stats()  # counted from activate(), at the run's start
        assert returns == [fastloop.Ev.END] and loop.ticks == 2000
        assert link.tx == 2000 and link.ok_reads + link.no_data_reads == 2000 and link.ok_reads > 1000
        assert loop.cs[C.FAULT] == 0.0 and link.rtt_count > 1000
        st = client.seg.read_stats()
        assert st["ticks"] == 2000 and st["driver_misses"] == link.no_data_reads
        # the round trips' histogram, by the kernel's stamps, in the statistics the loop publishes
        assert st["link_rtt_count"] == link.rtt_count and 0.0 < st["link_rtt_p50_us"] <= st["link_rtt_max_us"]
        assert np.isfinite(client.state()["t_s"]) and abs(loop.frame[S.ANGLE]) < 0.5  # angles from the device
    finally:
        client.close()
        loop.close()


def test_a_dead_device_trips_the_compiled_link_loop_as_a_sensor_timeout(
    emulator: Callable[..., tuple[str, int]],
) -> None:
    """The device stops answering mid-run: the compiled read's ERROR trips with the link fault's
    kind (a sensor timeout) within the timeout, and the joint is left in the safe state."""
    hw = TestbedHardware(emulator("--die-at", "1.0"), timeout_s=0.02)
    loop, client = _loop(hw, speed=1.0)
    try:
        loop.run(duration_s=3.0)
        assert loop.cs[C.FAULT] == Fault.SENSOR_TIMEOUT and hw.last_fault == LinkFault.RX_TIMEOUT
        assert client.state()["fault"] == Fault.SENSOR_TIMEOUT
        assert loop.cs[C.LAW] == Law.OFF
    finally:
        client.close()
        loop.close()


def test_a_trip_keeps_the_link_fault_it_latched_on() -> None:
    """The link's last fault moves on while the tripped loop keeps reading (a device that went quiet
    then refuses sends); the trip is described from the one it latched on, kept in the loop's vector."""
    from app.channels import N_CHANNELS
    from drivers.testbed.link import LK, new_link

    loop = ControlLoop(SimHardware(seed=1), name=f"softarm-test-{uuid.uuid4().hex[:8]}", speed=0.0)
    li, lf = fastloop.new_loop_vectors(0, 0, loop.dt)
    hists = fastloop.new_histograms()
    state, stats = np.zeros(shm.N_STATE + shm.N_JOINT_STATE), np.zeros(shm.N_STATS)
    seg = fastloop.Seg(np.zeros(shm.N_HEADER_WORDS, dtype=np.int64), np.zeros(4), np.zeros((4, N_CHANNELS)), state,
                       state.copy(), stats, stats.copy(), hists)  # fmt: skip
    tv = fastloop.scratch_tick(loop._tick_vectors())
    link = new_link(8, 2, 1, 1.0)  # no socket: every read is an ERROR (the link is not active)
    link_trips = np.full(len(LinkFault), int(Fault.SENSOR_TIMEOUT), dtype=np.int64)
    li[fastloop.LI.N_END] = 2
    fastloop.run_link(li, lf, tv, link, link_trips, seg)
    assert tv.cs[0, C.FAULT] == Fault.SENSOR_TIMEOUT
    assert li[fastloop.LI.TRIP_LINK_FAULT] == LinkFault.INACTIVE + 1
    link.lk[LK.LAST_FAULT] = LinkFault.SEND_FAILED  # a later error of the tripped loop
    li[fastloop.LI.N_END] = 4
    fastloop.run_link(li, lf, tv, link, link_trips, seg)
    assert li[fastloop.LI.TRIP_LINK_FAULT] == LinkFault.INACTIVE + 1  # still the one it latched on


def test_a_stopping_loop_says_so_before_it_ends_its_runs_as_aborted() -> None:
    """What its stop cuts is marked as such (HeaderWord.STOPPING), so that a reader (the queue)
    does not take the aborted run for an operator's abort."""
    from app.experiments.plans import StepPlan

    loop, client = _loop(SimHardware(seed=1))
    reader = shm.SegmentReader(loop.name, writable=False)
    try:
        seq = client.send(*client.plan_command(StepPlan(duration_s=5.0), "pi-mbpi"))
        loop.run(duration_s=0.5)
        assert client.wait(seq, 0.1).applied and not reader.stopping
        run = int(client.state()["plan_run"])
        client.close()
        loop.close()
        assert reader.stopping and reader.read_run(run)["status"] == "aborted"  # type: ignore[index]
    finally:
        reader.close()
