"""The hardware path end to end: the control process on the testbed driver, against the emulator.

As a lab runs it: the loop at its real-time settings (SCHED_FIFO, its own CPU), the emulator at
its own (a device keeps its 2 kHz, off the loop's CPU), the link's default timeouts (20 ms at
the host, 50 ms at the device). So these run in the serial pass, with the machine to themselves.
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from app.control.layout import Fault, Law
from app.rt import shm
from app.rt.client import ControlClient
from app.rt.shm import PlanStatus
from drivers.realtime import NO_RT_SPIN_US, RT_SPIN_US
from drivers.testbed.process import EmulatorProcess
from tests.system.procs import start_control, start_emulator, stop, wait_for

pytestmark = [pytest.mark.system, pytest.mark.serial]


@pytest.fixture
def stack(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[tuple[ControlClient, EmulatorProcess]]:
    faults = tuple(getattr(request, "param", ()))
    emulator, addr = start_emulator(tmp_path, *faults)
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    control = start_control(name, "--driver", "testbed", "--testbed-addr", addr, rt=True)
    client = ControlClient(name)
    yield client, emulator
    client.close()
    for proc in (control, emulator):
        stop(proc)
    shm.segment_path(name).unlink(missing_ok=True)


def test_a_cold_bring_up_never_trips_and_never_leaves_the_device_waiting(tmp_path: Path) -> None:
    """From a cold start of the emulator and of `softarm control`, the loop controls the joint (a
    set-point reached) with no trip, and at the device no gap between two commands of 20 ms or
    more, no command timeout (its safe state), one session.

    The loop compiles, locks memory and builds its segment before it sends the device a first
    command: a handshake followed by 150 ms of start-up was the device's 50 ms timeout, each time."""
    emulator, addr = start_emulator(tmp_path)
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    control = start_control(name, "--driver", "testbed", "--testbed-addr", addr, rt=True)
    client = ControlClient(name)
    try:
        assert client.seg.info["driver"] == "testbed" and client.seg.info["simulated"] is False
        wait_for(lambda: client.stats()["steady"] == 1.0, timeout_s=10.0)  # the loop's 2 s start-up is over
        assert client.set_controller("pi-mbpi").applied
        assert client.set_setpoint(0.25).applied
        wait_for(lambda: abs(client.latest()["angle_rad"] - 0.25) < 0.05, timeout_s=10.0)  # type: ignore[index]
        time.sleep(0.5)
        st = client.state()
        assert st["fault"] == 0.0, client.fault_name(st["fault"])
        fifo = os.geteuid() == 0  # as root the loop gets SCHED_FIFO, and spins for it
        assert client.seg.info["spin_us"] == (RT_SPIN_US if fifo else NO_RT_SPIN_US)
        assert client.stats()["rt_fifo"] == float(fifo)
        refused = client.attach_load(0.8, check=False)  # a simulator's load: not on a rig
        assert not refused.applied and "simulator" in refused.reason
    finally:
        client.close()
        stop(control)
        counters = emulator.stop()
        shm.segment_path(name).unlink(missing_ok=True)
    assert counters is not None
    assert counters["sessions"] == 1 and counters["commands"] > 6000
    assert counters["cmd_timeouts"] == 0 and counters["cmd_gaps_20ms"] == 0, counters


def _trip_after_motion(client: ControlClient, wait_s: float) -> dict[str, float]:
    """Hold, then move (a frozen encoder shows only in motion); link faults may trip before."""
    client.set_controller("pi-mbpi", check=False)
    client.set_setpoint(0.0, check=False)
    time.sleep(wait_s)
    client.set_setpoint(0.5, check=False)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        st = client.state()
        if st["fault"] != 0.0:
            return st
        time.sleep(0.02)
    return client.state()


@pytest.mark.parametrize(
    ("stack", "expected"),
    [
        (("--drop-rate", "0.9"), Fault.SENSOR_TIMEOUT),
        (("--delay-ms", "50"), Fault.SENSOR_TIMEOUT),
        (("--freeze-encoder-at", "2"), Fault.FROZEN_ENCODER),
    ],
    indirect=["stack"],
)
def test_emulator_faults_trip_with_their_cause(stack, expected: Fault) -> None:
    client, _ = stack
    st = _trip_after_motion(client, wait_s=2.5)
    assert st["fault"] == expected, client.fault_name(st["fault"])
    assert st["law"] == Law.OFF


@pytest.mark.parametrize("stack", [("--die-at", "3")], indirect=True)
def test_a_dead_device_trips_within_the_timeout(stack) -> None:
    client, emulator = stack
    client.set_controller("pi-mbpi")
    emulator.wait(10)  # it dies at 3 s of its own time
    died = time.monotonic()
    while client.state()["fault"] == 0.0 and time.monotonic() - died < 2.0:
        time.sleep(0.002)
    st = client.state()
    assert st["fault"] == Fault.SENSOR_TIMEOUT
    assert time.monotonic() - died < 0.5  # the link's timeout (20 ms) plus this test's polling, generously
    # The trip says what the link saw, and where it looked (the driver's own words).
    trip = wait_for(lambda: (t := client.trip()) is not None and t.detail is not None and t, timeout_s=2)
    assert trip.detail == f"no sensor datagram from {emulator.addr} for more than 20 ms", trip


def test_relay_auto_tuning_runs_on_the_testbed_path(stack) -> None:
    """The relay plan needs nothing of the simulator: on the testbed driver it finds the cycle."""
    import numpy as np

    from app.experiments.plans import RelayPlan, metrics_of

    client, _ = stack
    reader = shm.SegmentReader(client.name, writable=False)
    reader.next_index = reader.head  # follow from now on
    plan = RelayPlan(duration_s=4.0, settle_s=1.5)
    assert client.start_plan(plan, "pid").applied
    chunks = []
    deadline = time.monotonic() + 15.0
    while time.monotonic() < deadline:
        rows, idx, lost = reader.read_new()
        assert lost == 0
        chunks.append((rows, idx))
        st = client.state()
        if st["plan_active"] == 0.0 and st["plan_status"] != PlanStatus.RUNNING:
            break
        time.sleep(0.2)
    rows, idx, _ = reader.read_new()
    chunks.append((rows, idx))
    run = client.seg.read_run(int(client.state()["run_seq"]))
    assert run is not None and run["status"] == "completed" and client.state()["fault"] == 0.0
    data = np.concatenate([r for r, _ in chunks])
    index = np.concatenate([i for _, i in chunks])
    m = metrics_of(plan, data[(index >= run["start"]) & (index <= run["end"])])
    assert m["relay_cycles"] >= 5 and 5.0 < m["K_crit"] < 60.0 and 0.1 < m["T_crit_s"] < 0.4
    reader.close()
