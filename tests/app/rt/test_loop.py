"""The control loop in-process, as fast as it runs: commands, plans, the safety supervisor."""

from __future__ import annotations

import os
import subprocess
import threading
import time
import uuid

import numpy as np
import pytest

from app.channels import CH
from app.control.layout import N_GAINS, C, Fault, G, Law
from app.experiments.plans import LoadPlan, Plan, RelayPlan, SinePlan, StepPlan, TorqueStepPlan
from app.experiments.program import Prog
from app.rt import shm
from app.rt.client import ControlClient
from app.rt.commands import Cmd
from app.rt.loop import ControlLoop
from app.rt.shm import PlanStatus
from drivers.mock import FaultSchedule, MockHardware
from drivers.params import JointParams
from drivers.protocol import FaultKind, SensorFrame, Status
from drivers.sim.driver import SimHardware
from tests.system.procs import wait_for

NO_GAINS = np.zeros(2 * N_GAINS)  # a payload that overrides no gain


def mock_rig(faults: FaultSchedule) -> tuple[ControlLoop, ControlClient]:
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    loop = ControlLoop(MockHardware(faults, seed=1), name=name, speed=0.0)
    loop.open()
    return loop, ControlClient(name)


def do(loop: ControlLoop, client: ControlClient, kind: Cmd, *args: float, payload=None, text: str = ""):
    """Send a command, run one outer tick, return the loop's answer."""
    seq = client.send(kind, args, payload, text)
    loop.run(duration_s=0.005)
    return client.wait(seq, timeout_s=0.1)


def test_every_command_is_acknowledged_within_one_outer_tick(rig) -> None:
    loop, client = rig
    seq = client.send(Cmd.CONTROLLER, (client.presets.index("pi-mbpi"),), NO_GAINS)
    loop.run(duration_s=0.005)  # one outer tick: 10 inner ticks
    ack = client.wait(seq, timeout_s=0.01)
    assert ack.applied and ack.t_s <= 0.005
    assert client.state()["law"] == Law.PI_MBPI


def test_the_layout_header_keeps_room_to_grow(rig) -> None:
    """The JSON header (sections, codes, the loop's tables) must leave room for the next channels and sections."""
    _, client = rig
    used = shm.LAYOUT_OFFSET + int(client.seg.header[shm.HeaderWord.LAYOUT_LEN])
    assert used + 400 <= shm.HEADER_BYTES
    assert client.seg.info["codes"]["plan_status"]["2"] == "completed"


def test_controller_gains_setpoint_and_torque(rig) -> None:
    loop, client = rig
    assert do(loop, client, Cmd.CONTROLLER, client.presets.index("pid-zn"), payload=NO_GAINS).applied
    assert do(loop, client, Cmd.SETPOINT, 0.3).applied
    loop.run(duration_s=3.0)
    latest = client.latest()
    assert latest is not None and latest["reference_rad"] == 0.3
    assert latest["angle_rad"] == pytest.approx(0.3, abs=0.03)
    # Retune the active controller: its gains change, the command stays continuous.
    client.send(Cmd.GAINS, (client.presets.index("pid-zn"),), _gains({"Kp": 0.8}))
    before = loop.cs[C.DP]
    loop.run(duration_s=0.0005)
    assert loop.g[G.KP] == 0.8 and abs(loop.cs[C.DP] - before) < 0.05
    # Out of the joint limits: refused, nothing changes.
    ack = do(loop, client, Cmd.SETPOINT, 3.0)
    assert not ack.applied and "limits" in ack.reason
    assert client.latest()["reference_rad"] == 0.3
    # Torque mode.
    assert do(loop, client, Cmd.CONTROLLER, client.presets.index("torque"), payload=NO_GAINS).applied
    assert do(loop, client, Cmd.TORQUE, 0.5).applied
    loop.run(duration_s=0.5)
    assert client.latest()["torque_ref_nm"] == 0.5


def _gains(values: dict[str, float]) -> np.ndarray:
    from app.rt.commands import pack_gains

    buf = NO_GAINS.copy()
    pack_gains(values, buf)
    return buf


def test_invalid_gains_are_refused_by_the_loop_and_change_nothing(rig) -> None:
    loop, client = rig
    before = loop.gains["pid-zn"].copy()
    for bad in (np.nan, -1.0, np.inf):
        ack = do(loop, client, Cmd.GAINS, client.presets.index("pid-zn"), payload=_gains({"Kp": bad}))
        assert not ack.applied and ack.reason == "invalid value"
    np.testing.assert_array_equal(loop.gains["pid-zn"], before)
    ack = do(loop, client, Cmd.CONTROLLER, 99.0, payload=NO_GAINS)
    assert not ack.applied and "unknown controller" in ack.reason
    ack = do(loop, client, 42)  # type: ignore[arg-type]
    assert not ack.applied and ack.reason == "unknown command"


def test_client_side_validation_names_the_field(rig) -> None:
    _, client = rig
    with pytest.raises(ValueError, match="Kp"):
        client.set_gains("pid-zn", {"Kp": float("nan")}, timeout_s=0.01)
    with pytest.raises(ValueError, match="controller"):
        client.set_controller("lqr", timeout_s=0.01)


def test_a_step_plan_runs_to_completion_and_matches_the_headless_run(rig) -> None:
    """With the sim driver the plant advances exactly each tick: live ≈ headless."""
    from app.experiments.runner import run_metrics, simulate_plan

    loop, client = rig
    plan = StepPlan(steps=[(0.2, 0.3)], duration_s=1.5)
    seq = client.send(Cmd.PLAN, (client.presets.index("pi-mbpi"),), np.concatenate([plan.program(), NO_GAINS]),
                      text="run-1")  # fmt: skip
    loop.run(duration_s=0.01)
    assert client.wait(seq, 0.1).applied
    st = client.state()
    assert st["plan_active"] == 1.0 and st["plan_status"] == PlanStatus.RUNNING
    run = client.seg.read_run(int(st["run_seq"]))
    assert run is not None and run["doc"] == "run-1" and run["kind"] == "plan" and run["status"] == "running"
    loop.run(duration_s=1.6)
    st = client.state()
    assert st["plan_status"] == PlanStatus.COMPLETED and st["plan_active"] == 0.0
    start, end = int(st["plan_start_index"]), int(st["plan_end_index"])
    assert end - start == pytest.approx(1.5 * 2000, abs=2)
    reader = shm.SegmentReader(client.name)
    reader.next_index = start
    rows, idx, lost = reader.read_new()
    assert lost == 0
    rows = rows[idx < end]
    live_angle = rows[:, CH["angle_rad"]]
    headless = simulate_plan(plan, "pi-mbpi", seed=1)
    head_angle = headless.data[: live_angle.size, CH["angle_rad"]]
    assert np.max(np.abs(live_angle - head_angle)) < 0.01  # rad: noise realisations differ
    live_m = run_metrics_from(rows, plan)
    head_m = run_metrics(headless)
    assert live_m["rise_time_s"] == pytest.approx(head_m["rise_time_s"], rel=0.1)
    assert live_m["overshoot_pct"] == pytest.approx(head_m["overshoot_pct"], abs=2.0)
    reader.close()


def run_metrics_from(rows: np.ndarray, plan) -> dict:
    from app.experiments.metrics import compute_metrics

    t = rows[:, CH["t_s"]] - rows[0, CH["t_s"]]
    return compute_metrics(t, rows[:, CH["reference_rad"]], rows[:, CH["angle_rad"]], rows[:, CH["dp_cmd_kgcm2"]],
                           step_times_s=plan.step_times_s())  # fmt: skip


def test_a_plan_can_be_aborted_and_a_second_plan_is_refused_while_one_runs(rig) -> None:
    loop, client = rig
    payload = np.concatenate([SinePlan().program(), NO_GAINS])
    assert do(loop, client, Cmd.PLAN, client.presets.index("pi-mbpi"), payload=payload).applied
    loop.run(duration_s=0.5)
    ack = do(loop, client, Cmd.PLAN, client.presets.index("pid-zn"), payload=payload)
    assert not ack.applied and "plan is running" in ack.reason
    ack = do(loop, client, Cmd.SETPOINT, 0.1)
    assert not ack.applied and "plan is running" in ack.reason
    assert do(loop, client, Cmd.ABORT).applied
    st = client.state()
    assert st["plan_status"] == PlanStatus.ABORTED and st["plan_active"] == 0.0
    assert not do(loop, client, Cmd.ABORT).applied  # nothing to abort


def test_load_plans_attach_and_detach_the_load(rig) -> None:
    loop, client = rig
    payload = np.concatenate([LoadPlan(steps=[(0.1, 0.2)], duration_s=0.5, attach_at_s=0.2).program(), NO_GAINS])
    assert do(loop, client, Cmd.PLAN, client.presets.index("pi-mbpi"), payload=payload).applied
    loop.run(duration_s=0.1)
    assert client.latest()["inertia_kgm2"] == pytest.approx(0.0085)
    loop.run(duration_s=0.2)
    assert client.latest()["inertia_kgm2"] == pytest.approx(0.036, rel=1e-3)
    loop.run(duration_s=0.3)
    assert client.state()["plan_status"] == PlanStatus.COMPLETED
    assert client.latest()["inertia_kgm2"] == pytest.approx(0.0085)
    assert do(loop, client, Cmd.LOAD, 0.8).applied
    loop.run(duration_s=0.01)
    assert client.latest()["inertia_kgm2"] == pytest.approx(0.036, rel=1e-3)
    assert not do(loop, client, Cmd.LOAD, -1.0).applied


def test_the_plan_run_is_published(rig) -> None:
    """plan_run names the plan's row in the runs table, also after a free recording began."""
    loop, client = rig
    assert client.state()["plan_run"] == 0 and client.seg.read_run(0) is None  # no phantom run 0
    payload = np.concatenate([StepPlan(steps=[(0.1, 0.1)], duration_s=0.2).program(), NO_GAINS])
    assert do(loop, client, Cmd.PLAN, client.presets.index("pi-mbpi"), payload=payload, text="p").applied
    assert do(loop, client, Cmd.RECORD, 1.0, text="f").applied
    loop.run(duration_s=0.3)
    st = client.state()
    assert st["run_seq"] == 2 and st["plan_run"] == 1 and st["plan_status"] == PlanStatus.COMPLETED
    run = client.seg.read_run(int(st["plan_run"]))
    assert run is not None and run["kind"] == "plan" and run["status"] == "completed" and run["doc"] == "p"


class BareSim:
    """The simulator behind nothing but the Protocol: no load, clamp, params or inertia to offer."""

    name = "bare"
    simulated = True

    def __init__(self) -> None:
        self._sim = SimHardware(seed=1)

    def configure(self) -> Status:
        return self._sim.configure()

    def activate(self) -> Status:
        return self._sim.activate()

    def read(self, t_s: float, period_s: float, out: SensorFrame) -> Status:
        return self._sim.read(t_s, period_s, out)

    def write(self, t_s: float, period_s: float, dp_cmd_kgcm2: float) -> Status:
        return self._sim.write(t_s, period_s, dp_cmd_kgcm2)

    def deactivate(self) -> Status:
        return self._sim.deactivate()


def test_a_driver_without_capabilities_runs_and_refuses_what_it_cannot_do() -> None:
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    loop = ControlLoop(BareSim(), name=name, speed=0.0)
    loop.open()
    client = ControlClient(name)
    try:
        assert loop.caps.names() == []
        assert do(loop, client, Cmd.CONTROLLER, client.presets.index("pi-mbpi"), payload=NO_GAINS).applied
        for kind, args in ((Cmd.LOAD, (0.8,)), (Cmd.PLANT, (0.05, float("nan")))):
            ack = do(loop, client, kind, *args)
            assert not ack.applied and ack.reason == "only on the simulator"
        payload = np.concatenate([TorqueStepPlan(duration_s=0.5).program(), NO_GAINS])
        ack = do(loop, client, Cmd.PLAN, client.presets.index("pi-mbpi"), payload=payload)
        assert not ack.applied and ack.reason == "only on the simulator"  # nothing to clamp the joint with
        loop.run(duration_s=0.1)
        assert client.latest()["inertia_kgm2"] == loop.model.J  # the model's, as the driver cannot tell
        assert client.state()["fault"] == 0.0
        _, plant = client.seg.read_doc(shm.DOC_PLANT)
        assert '"params": {}' in plant
    finally:
        client.close()
        loop.close()


def test_a_torque_plan_clamps_the_joint(rig) -> None:
    loop, client = rig
    payload = np.concatenate([TorqueStepPlan(duration_s=1.0).program(), NO_GAINS])
    assert do(loop, client, Cmd.PLAN, client.presets.index("pi-mbpi"), payload=payload).applied
    loop.run(duration_s=1.1)
    assert client.state()["plan_status"] == PlanStatus.COMPLETED
    assert loop.cs[C.LAW] == Law.PI_MBPI  # back to the cascade after the torque plan


def test_estop_trips_latches_and_reset_clears(rig) -> None:
    loop, client = rig
    do(loop, client, Cmd.CONTROLLER, client.presets.index("pi-mbpi"), payload=NO_GAINS)
    do(loop, client, Cmd.SETPOINT, 0.4)
    loop.run(duration_s=1.0)
    assert abs(client.latest()["dp_cmd_kgcm2"]) > 0.5
    assert do(loop, client, Cmd.ESTOP).applied
    st = client.state()
    assert st["fault"] == Fault.ESTOP and st["law"] == Law.OFF and st["fault_t_s"] > 0.9
    loop.run(duration_s=1.0)
    assert client.latest()["dp_cmd_kgcm2"] == 0.0  # ramped to the safe state
    trip = client.trip()  # described: what tripped, when, in words
    assert trip is not None and (trip.cause, trip.t_s) == ("estop", st["fault_t_s"])
    assert trip.detail == "an emergency stop was commanded (the audit log says by whom)"
    for kind, args in ((Cmd.CONTROLLER, (1.0,)), (Cmd.SETPOINT, (0.1,))):
        ack = do(loop, client, kind, *args, payload=NO_GAINS)
        assert not ack.applied and ack.reason.startswith(f"tripped (estop at {st['fault_t_s']:.3f} s: an emergency")
        assert ack.reason.endswith("reset with `softarm reset`, the panel's Reset or POST /api/reset"), ack.reason
    assert do(loop, client, Cmd.RESET).applied
    assert client.trip() is None
    st = client.state()
    assert st["fault"] == 0.0 and st["law"] == Law.OFF  # nothing resumes by itself


def test_record_and_plant_commands(rig) -> None:
    loop, client = rig
    assert do(loop, client, Cmd.RECORD, 1.0, text="free-1").applied
    st = client.state()
    assert st["recording"] == 1.0 and st["record_start_index"] >= 0
    loop.run(duration_s=0.2)
    assert do(loop, client, Cmd.RECORD, 0.0).applied
    st = client.state()
    assert st["recording"] == 0.0 and st["record_end_index"] - st["record_start_index"] >= 400
    assert do(loop, client, Cmd.PLANT, 0.05, float("nan")).applied
    assert loop.hw.params.T_C == 0.05  # type: ignore[attr-defined]
    assert not do(loop, client, Cmd.PLANT, -1.0, float("nan")).applied


@pytest.mark.parametrize(
    ("faults", "expected", "by_s"),
    [
        (FaultSchedule(nan_at_s=0.5), Fault.SENSOR_NAN, 0.501),
        (FaultSchedule(missing_reads_at_s=0.5), Fault.SENSOR_TIMEOUT, 0.512),
        (FaultSchedule(error_at_s=0.5), Fault.DRIVER, 0.501),
        (FaultSchedule(error_at_s=0.5, error_kind=FaultKind.LINK_TIMEOUT), Fault.SENSOR_TIMEOUT, 0.501),
        (FaultSchedule(encoder_jump_at_s=0.5), Fault.ENCODER_JUMP, 0.501),
        (FaultSchedule(pressure_step_at_s=0.5), Fault.PRESSURE_RATE, 0.51),
        (FaultSchedule(freeze_encoder_at_s=0.5), Fault.FROZEN_ENCODER, 1.2),
    ],
)
def test_sensor_faults_trip_to_the_safe_state_in_bounded_time(
    faults: FaultSchedule, expected: Fault, by_s: float
) -> None:
    loop, client = mock_rig(faults)
    try:
        do(loop, client, Cmd.CONTROLLER, client.presets.index("pi-mbpi"), payload=NO_GAINS)
        # A motion the frozen-encoder check can see: Δp has to change by more than 0.4.
        do(loop, client, Cmd.SETPOINT, 0.0)
        loop.run(duration_s=0.45)
        client.send(Cmd.SETPOINT, (0.6,))
        loop.run(duration_s=1.5)
        st = client.state()
        assert st["fault"] == expected, client.fault_name(st["fault"])
        assert 0.5 <= st["fault_t_s"] <= by_s
        assert st["law"] == Law.OFF
        assert client.latest()["dp_cmd_kgcm2"] == 0.0 or abs(loop.cs[C.DP]) < 2.0
    finally:
        client.close()
        loop.close()


def test_no_fault_without_faults() -> None:
    loop, client = mock_rig(FaultSchedule())
    try:
        do(loop, client, Cmd.CONTROLLER, client.presets.index("pi-mbpi"), payload=NO_GAINS)
        do(loop, client, Cmd.SETPOINT, 0.6)
        loop.run(duration_s=2.0)
        assert client.state()["fault"] == 0.0
    finally:
        client.close()
        loop.close()


def test_a_trip_during_an_open_loop_plan_ramps_from_the_command_on_the_valves() -> None:
    """The safe state starts from what the valves were given, not from a law's idle output."""
    from app.experiments.plans import OpenLoopStepPlan

    loop, client = mock_rig(FaultSchedule(nan_at_s=0.6))
    try:
        reader = shm.SegmentReader(client.name)
        reader.next_index = reader.head
        plan = OpenLoopStepPlan(dp_kgcm2=1.0, step_at_s=0.1, duration_s=2.0)
        do(
            loop,
            client,
            Cmd.PLAN,
            client.presets.index("pid-zn"),
            payload=np.concatenate([plan.program(), NO_GAINS]),
        )
        loop.run(duration_s=1.2)
        rows, _, _ = reader.read_new()
        dp = rows[:, CH["dp_cmd_kgcm2"]]
        assert dp.max() == pytest.approx(1.0)
        assert np.max(np.abs(np.diff(dp[dp.argmax() :]))) <= 4.0 / 2000 + 1e-12  # ramps at the off rate
        assert dp[-1] < 1.0 and client.state()["fault"] == Fault.SENSOR_NAN
        reader.close()
    finally:
        client.close()
        loop.close()


def test_acall_awaits_the_answer_on_an_event_loop(rig) -> None:
    """The async path the API server uses: the event loop keeps running while it waits."""
    import asyncio

    from app.rt.client import CommandRefusedError

    loop, client = rig

    async def main() -> tuple[bool, int]:
        ticks = 0

        async def other_work() -> None:  # not starved while the command is pending
            nonlocal ticks
            while True:
                ticks += 1
                await asyncio.sleep(0)

        bystander = asyncio.create_task(other_work())
        pending = asyncio.create_task(client.acall(client.controller_command("pi-mbpi")))
        await asyncio.sleep(0.01)  # sent; the loop has not run yet
        assert not pending.done()
        loop.run(duration_s=0.005)  # (it installs signal handlers: main thread only)
        ack = await pending
        bystander.cancel()
        return ack.applied, ticks

    applied, ticks = asyncio.run(main())
    assert applied and client.state()["law"] == Law.PI_MBPI and ticks > 10
    with pytest.raises(TimeoutError, match="no answer"):  # nobody runs the loop now
        asyncio.run(client.acall(client.setpoint_command(0.1), timeout_s=0.05))
    loop.run(duration_s=0.005)  # drain that command

    async def refused() -> None:
        pending = asyncio.create_task(client.acall(client.setpoint_command(9.0)))  # beyond the joint limits
        await asyncio.sleep(0)
        loop.run(duration_s=0.005)
        await pending

    with pytest.raises(CommandRefusedError, match="setpoint: refused"):
        asyncio.run(refused())


def test_a_stopped_loop_ends_its_open_runs_as_aborted() -> None:
    """Any stop (SIGTERM, the supervisor's death, a duration) leaves no run running in the runs table;
    the stopped runs hold the safe-stop ramp (the joint until it was safe), to Δp 0."""
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    loop = ControlLoop(SimHardware(seed=1), name=name, speed=0.0)
    loop.open()
    client = ControlClient(name)
    payload = np.concatenate([SinePlan().program(), NO_GAINS])
    assert do(loop, client, Cmd.PLAN, client.presets.index("pi-mbpi"), payload=payload).applied
    assert do(loop, client, Cmd.RECORD, 1.0, text="free").applied
    loop.run(duration_s=0.2)
    head = client.seg.head
    loop.close()  # the segment is gone; this mapping still reads it
    end = client.seg.head
    assert end > head  # the ramp ran: a sine under way leaves Δp off 0
    runs = [client.seg.read_run(seq) for seq in (1, 2)]
    assert [(r["kind"], r["status"], r["end"]) for r in runs if r] == [
        ("plan", "aborted", end),
        ("free", "aborted", end),
    ]
    last = client.latest()
    assert last is not None and last["dp_cmd_kgcm2"] == 0.0
    assert client.state()["plan_status"] == PlanStatus.ABORTED and client.state()["recording"] == 0.0
    client.close()


def test_a_faster_loop_does_not_wait_for_a_dead_recorder() -> None:
    """At speed ≠ 1 the loop waits for a live recorder's cursor, but a cursor that stays put is given up."""
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    loop = ControlLoop(SimHardware(seed=1), name=name, speed=1000.0, recorder_give_up_s=0.05)
    loop.open()
    try:
        assert loop.writer is not None
        loop.writer.header[shm.HeaderWord.RECORDER_NEXT] = 0  # a recorder that died at the first sample
        t0 = time.monotonic()
        loop.run(duration_s=15.0)  # 30 000 ticks: past half the ring (16 384) behind it
        # One wait of 0.05 s, then no more (waiting on each of the ~13 600 later ticks would take 11 min).
        assert loop.ticks == 30_000 and time.monotonic() - t0 < 6.0
        assert loop._stale_cursor == 0  # it did wait for that cursor, and gave it up
    finally:
        loop.close()


def test_a_loop_waiting_for_its_recorder_keeps_beating() -> None:
    """Waiting for a slow recorder is the loop pacing simulated time, not a hang: its heartbeat
    goes on (the supervisor restarts a loop whose heartbeat is a second old, and a run in
    progress would be cut)."""
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    loop = ControlLoop(SimHardware(seed=1), name=name, speed=1000.0, recorder_give_up_s=1.5)
    loop.open()
    reader = shm.SegmentReader(name)
    ages: list[float] = []
    done = threading.Event()

    def watch() -> None:
        while not done.is_set():
            ages.append(reader.heartbeat_age_s())
            time.sleep(0.01)

    watcher = threading.Thread(target=watch)
    try:
        assert loop.writer is not None
        loop.writer.header[shm.HeaderWord.RECORDER_NEXT] = 0  # a recorder stuck at the first sample
        watcher.start()
        loop.run(duration_s=15.0)  # past half the ring behind it: 1.5 s of waiting
        done.set()
        watcher.join()
        assert loop._stale_cursor == 0  # it did wait the 1.5 s for that cursor
        beating = [a for a in ages if a != float("inf")]  # from its first beat on
        assert len(beating) > 50 and max(beating) < 0.5, max(beating)
    finally:
        done.set()
        reader.close()
        loop.close()


def test_a_live_recorder_slow_to_finish_a_run_loses_no_sample_of_the_next(tmp_path) -> None:
    """Faster than real time the loop paces itself to a live recorder, however long it takes to
    finish a run's file (under a loaded suite, longer than the 1 s a dead one is given, and the
    next run's samples left the ring unseen), and a run the recorder has yet to see is covered
    by its cursor: at 1000x, two plans back to back, the first's file taking 1.5 s, both whole."""
    from app.experiments.catalog import Catalog
    from app.experiments.runfile import read_run
    from app.rt.recorder import Recorder

    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    loop = ControlLoop(SimHardware(seed=1), name=name, speed=1000.0, recorder_give_up_s=0.2)
    loop.open()
    rec = Recorder(name, tmp_path)
    finish = rec._close

    def slow_finish(seq: int, status: str) -> None:
        time.sleep(1.5)  # a loaded machine writing the run's HDF5 file
        finish(seq, status)

    rec._close = slow_finish  # type: ignore[method-assign]
    done = threading.Event()

    def follow() -> None:  # the recorder's poll, slower than its 10 ms: a run it has yet to see
        while not done.is_set():
            rec.step()
            time.sleep(0.05)

    client = ControlClient(name)
    plans = [StepPlan(duration_s=0.5), StepPlan(duration_s=2.0)]

    def operate() -> None:  # the second plan sent once the first is over, as the queue does
        for n, plan in enumerate(plans, start=1):
            client.send(*client.plan_command(plan, "pi-mbpi"))
            wait_for(lambda n=n: _plan_over(client, n), timeout_s=60.0)
        wait_for(lambda: len(Catalog(tmp_path).list()) == 2, timeout_s=60.0)  # both files written
        loop.request_stop()

    threads = [threading.Thread(target=follow), threading.Thread(target=operate)]
    # Attached before the loop runs, as `softarm run` starts it: in this process, the compiled loop
    # holds the interpreter while it ticks, so a recorder thread's first look could come any time.
    rec.step()
    try:
        for th in threads:
            th.start()
        loop.run(duration_s=3600.0)  # until operate() stops it
    finally:
        threads[1].join(60)
        done.set()
        threads[0].join(60)
        rec.drain()
        client.close()
        loop.close()
    entries = sorted(Catalog(tmp_path).list(), key=lambda e: e.started_utc)
    assert [e.status for e in entries] == ["completed", "completed"]
    samples = [read_run(e.path)[1]["t_s"].size for e in entries]
    assert samples == [1000, 4000] and not any(e.meta.gaps for e in entries), samples  # every tick of each run


def _held_by_a_live_recorder(**options: float) -> ControlLoop:
    """A loop at 1000× whose recorder (this process, alive) is stuck at the first sample."""
    loop = ControlLoop(SimHardware(seed=1), name=f"softarm-test-{uuid.uuid4().hex[:8]}", speed=1000.0, **options)
    loop.open()
    assert loop.writer is not None
    header = loop.writer.header
    header[shm.HeaderWord.RECORDER_NEXT], header[shm.HeaderWord.RECORDER_PID] = 0, os.getpid()
    return loop


def _recorder_leaves(loop: ControlLoop) -> None:
    assert loop.writer is not None
    header = loop.writer.header
    header[shm.HeaderWord.RECORDER_NEXT], header[shm.HeaderWord.RECORDER_PID] = -1, 0


def test_a_recorder_that_leaves_is_not_waited_for() -> None:
    """A live recorder's cursor holds a faster loop; once it leaves (cursor −1, no pid) the loop goes
    on at once, not after the seconds a dead recorder is given."""
    loop = _held_by_a_live_recorder(recorder_give_up_s=5.0)
    try:

        def leave() -> None:
            time.sleep(0.3)
            _recorder_leaves(loop)

        threading.Thread(target=leave).start()
        loop.run(duration_s=15.0)  # past half the ring behind the cursor: it waits, until the recorder leaves
        # It went on because the recorder left, not because it gave its cursor up as a dead one's
        # after 5 s (it would have marked it stale): what it did, not how long it took on this machine.
        assert loop.ticks == 30_000 and loop._stale_cursor == -2
    finally:
        loop.close()


def test_the_loop_answers_commands_while_it_waits_for_the_recorder() -> None:
    """Faster than real time the loop pauses for a live recorder that is behind; a command sent
    meanwhile is answered then, not after the wait (the queue once stopped a campaign on a set-point
    the loop left unanswered for 2 s while its restarted recorder caught up)."""
    loop = _held_by_a_live_recorder(recorder_stuck_s=600.0)
    try:
        answers: list[bool] = []

        def operate() -> None:
            client = ControlClient(loop.name)
            try:
                wait_for(lambda: loop.writer is not None and loop.writer.head > loop.writer.capacity // 2)
                answers.append(client.set_controller("pid").applied)  # within the client's 2 s, or TimeoutError
                answers.append(loop.ticks <= loop.writer.capacity // 2 + 2000)  # still waiting when answered
            finally:
                client.close()
                _recorder_leaves(loop)

        th = threading.Thread(target=operate)
        th.start()
        loop.run(duration_s=15.0)
        th.join(10)
        assert answers == [True, True]
        assert loop.ticks == 30_000 and loop._stale_cursor == -2  # it waited; it never gave the recorder up
    finally:
        loop.close()


def _plan_over(client: ControlClient, n: int) -> bool:
    """Whether the loop's n-th plan has started and is over."""
    st = client.state()
    return bool(st["plan_seq"] == n and st["plan_status"] != PlanStatus.RUNNING)


# -- plans within the joint limits ---------------------------------------------------------

SMALL_JOINT = JointParams(l_max=0.1)  # angle limit 0.15 · 0.1 / 0.019 = 0.79 rad (0.74 less the margin)
BEYOND_A_SMALL_JOINT: list[tuple[Plan, str]] = [
    (StepPlan(steps=[(0.1, 0.2), (0.3, -1.0)], duration_s=0.5), "plan.steps"),
    (LoadPlan(steps=[(0.1, 0.9)], duration_s=0.5), "plan.steps"),
    (SinePlan(offset_rad=0.5, amplitude_rad=0.5, duration_s=0.5), "plan.amplitude_rad"),
    (TorqueStepPlan(clamp_angle_rad=1.0, duration_s=0.5), "plan.clamp_angle_rad"),
    (RelayPlan(angle_rad=-0.9, duration_s=3.0, settle_s=1.0), "plan.angle_rad"),
]


@pytest.mark.parametrize(("plan", "field"), BEYOND_A_SMALL_JOINT, ids=lambda p: getattr(p, "kind", p))
def test_a_plan_beyond_this_rigs_joint_limits_is_refused_naming_the_field(plan: Plan, field: str) -> None:
    """Valid for the plan model (±1.5 rad), yet beyond this rig's limits: refused at its start,
    by the client naming the field (the API's 422) and by the loop itself (a raw command)."""
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    loop = ControlLoop(SimHardware(seed=1), name=name, model=SMALL_JOINT, speed=0.0)
    loop.open()
    client = ControlClient(name)
    try:
        controller = "pi-mbpi"
        with pytest.raises(ValueError, match=rf"^{field}: the reference angle reaches .*\(this rig's joint limits\)$"):
            client.plan_command(plan, controller)
        ack = do(loop, client, Cmd.PLAN, client.presets.index(controller),
                 payload=np.concatenate([plan.program(), NO_GAINS]))  # fmt: skip
        assert not ack.applied and ack.reason == "outside the joint limits"
        assert client.state()["plan_seq"] == 0 and client.state()["run_seq"] == 0  # nothing started
        within = client.plan_command(StepPlan(steps=[(0.1, 0.7)], duration_s=0.2), controller)
        assert do(loop, client, within.kind, *within.args, payload=within.payload, text=within.text).applied
    finally:
        client.close()
        loop.close()


def _program(plan: Plan, **words: float) -> np.ndarray:
    prog = plan.program()
    for word, value in words.items():
        prog[Prog[word]] = value
    return np.concatenate([prog, NO_GAINS])


def test_the_loop_checks_a_raw_program_once_at_its_start(rig) -> None:
    """A program that did not come through the plan models: beyond the limits, malformed, non-finite."""
    loop, client = rig
    pid = client.presets.index("pi-mbpi")
    cases = [
        (_program(SinePlan(), OFFSET=1.0, AMP=1.5), "outside the joint limits"),  # 2.5 rad at its peak
        (_program(StepPlan(), INITIAL=-2.0), "outside the joint limits"),
        (_program(TorqueStepPlan(), CLAMP=1.7, HOLD=0.0), "outside the joint limits"),
        (_program(StepPlan(), NSTEPS=1e6), "invalid value"),  # the compiled code would read past the program
        (_program(StepPlan(), NSTEPS=2.5), "invalid value"),
        (_program(StepPlan(), KIND=42.0), "invalid value"),
        (_program(StepPlan(), LOAD_KG=50.0), "invalid value"),
        (_program(TorqueStepPlan(), CLAMP=float("inf")), "invalid value"),
        (_program(SinePlan(), AMP=float("nan")), "invalid value"),
    ]
    for payload, reason in cases:
        ack = do(loop, client, Cmd.PLAN, pid, payload=payload)
        assert not ack.applied and ack.reason == reason, payload[:16]
    assert client.state()["plan_seq"] == 0
    assert do(loop, client, Cmd.PLAN, pid, payload=_program(SinePlan(), OFFSET=0.5, AMP=1.0)).applied


# -- stopping --------------------------------------------------------------------------------


class TimedSim(SimHardware):
    """The simulator, noting when each command went out (perf_counter ns)."""

    def __init__(self) -> None:
        super().__init__(seed=1)
        self.writes_ns: list[int] = []

    def write(self, t_s: float, period_s: float, dp_cmd_kgcm2: float) -> Status:
        self.writes_ns.append(time.perf_counter_ns())
        return super().write(t_s, period_s, dp_cmd_kgcm2)


def test_the_safe_stop_ramp_keeps_the_loops_period() -> None:
    """In real time Δp falls at the off rate on the valves' clock: ~500 commands over 0.25 s from
    1 kg/cm², one per 0.5 ms, not a burst within milliseconds (a step to 0 on a testbed)."""
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    hw = TimedSim()
    loop = ControlLoop(hw, name=name, speed=1.0)
    loop.open()
    loop.run(duration_s=0.01)
    loop.cs[C.DP] = 1.0  # a command on the valves when the stop comes
    hw.writes_ns.clear()
    t0_ns = time.perf_counter_ns()
    loop.close()
    sent_ns = np.array(hw.writes_ns) - t0_ns
    assert 490 <= sent_ns.size <= 510  # 1 kg/cm² at 4 kg/cm²/s: 0.25 s of ticks
    # Command k goes out at its tick's deadline or later (a loaded machine is late), never ahead of it.
    deadlines_ns = (np.arange(sent_ns.size) + 1) * loop.period_ns
    assert np.all(sent_ns >= deadlines_ns), (sent_ns - deadlines_ns).min()


def test_a_killed_writers_segment_is_replaced_though_its_pid_now_names_another_process() -> None:
    """The control lock says who writes the segment: what a killed writer left is replaced,
    even when its pid has gone to a live process meanwhile."""
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    left = shm.SegmentWriter(name)  # what a killed control process leaves: ALIVE set, never closed
    with subprocess.Popen(["sleep", "30"]) as other:
        try:
            left.header[shm.HeaderWord.PID] = other.pid  # ...its pid reused
            loop = ControlLoop(SimHardware(seed=1), name=name, speed=0.0)
            loop.open()
            seg = shm.SegmentReader(name)
            assert seg.writer_pid == os.getpid() and seg.inode != left.inode
            seg.close()
            loop.close()
        finally:
            other.kill()
            left.close(unlink=False)


# -- the tick path ---------------------------------------------------------------------------


def test_a_faster_loop_checks_the_recorders_lag_without_a_call_per_tick(monkeypatch: pytest.MonkeyPatch) -> None:
    """At speed ≠ 1 a recorder that keeps up costs the tick one comparison, no wait call."""
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    loop = ControlLoop(SimHardware(seed=1), name=name, speed=0.0)
    loop.open()
    calls: list[int] = []
    monkeypatch.setattr(loop, "_wait_for_recorder", lambda *_: calls.append(1))
    try:
        assert loop.writer is not None
        loop.writer.header[shm.HeaderWord.RECORDER_NEXT] = 0  # a recorder at the first sample...
        loop.run(duration_s=1.0)  # ...2000 samples behind: less than half the ring
        assert calls == []
        loop.writer.header[shm.HeaderWord.RECORDER_NEXT] = 0
        loop.run(duration_s=8.0)  # 18 000 behind: now it is waited for
        assert len(calls) > 0
    finally:
        loop.close()


class _NoLookups:
    def __getattr__(self, name: str) -> None:
        raise AssertionError(f"an enum lookup on the tick path: Status.{name}")


def test_the_tick_path_looks_up_no_status_member(monkeypatch: pytest.MonkeyPatch) -> None:
    """The loop's tick and the mock driver compare plain ints (an IntEnum lookup costs ~0.07 µs)."""
    import app.rt.loop
    import drivers.mock

    loop, client = mock_rig(FaultSchedule(error_at_s=0.05))
    try:
        monkeypatch.setattr(app.rt.loop, "Status", _NoLookups())
        monkeypatch.setattr(drivers.mock, "Status", _NoLookups(), raising=False)
        for _ in range(200):  # before and after the driver's ERROR
            loop._one_tick(loop.ticks * loop.dt)
            loop.ticks += 1
        assert loop.cs[C.FAULT] == Fault.DRIVER
    finally:
        monkeypatch.undo()
        client.close()
        loop.close()
