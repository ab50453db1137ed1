"""The live loop on a rig of several joints: every joint ticked in the one compiled loop, a plan on
one joint while the others hold, each joint's sample, state, gains and model in the segment, a trip
on one joint the whole rig's, and the recorder's file of every joint."""

from __future__ import annotations

import math
import uuid
from collections.abc import Iterator

import numpy as np
import pytest

from app.channels import CH
from app.control.layout import Fault
from app.experiments.catalog import run_path
from app.experiments.plans import SinePlan, StepPlan
from app.experiments.runfile import read_joints
from app.rigs.store import load_rig
from app.rt import shm
from app.rt.client import Ack, Command, ControlClient
from app.rt.commands import Cmd
from app.rt.joints import JointSpec
from app.rt.loop import ControlLoop
from app.rt.recorder import Recorder
from drivers.protocol import S, SensorFrame, Status
from drivers.sim.driver import SimHardware

PAIR = load_rig("testbed-pair", None)


class PythonSim(SimHardware):
    """The same simulator with its read in Python: the loop must take the interpreted path."""

    def read(self, t_s: float, period_s: float, out: SensorFrame) -> Status:
        return super().read(t_s, period_s, out)


class GoesNaN(PythonSim):
    """A joint whose encoder reads NaN from 0.2 s on: its supervisor's fault."""

    def read(self, t_s: float, period_s: float, out: SensorFrame) -> Status:
        status = super().read(t_s, period_s, out)
        if t_s >= 0.2:
            out[S.ANGLE] = math.nan
        return status


def _specs(kind: type[SimHardware] = SimHardware, seed: int = 1) -> list[JointSpec]:
    return [JointSpec(j.name, kind(j.plant, seed=seed, stream=k), j.controller_model(), None, j.angle_limit_rad)
            for j, k in zip(PAIR.joints, PAIR.noise_streams(), strict=True)]  # fmt: skip


def _open(specs: list[JointSpec] | SimHardware, **kw: object) -> tuple[ControlLoop, ControlClient]:
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    loop = ControlLoop(specs, name=name, speed=0.0, controller="pi-mbpi", **kw)  # type: ignore[arg-type]
    loop.open()
    return loop, ControlClient(name)


@pytest.fixture
def pair() -> Iterator[tuple[ControlLoop, ControlClient]]:
    loop, client = _open(_specs(), rig_doc=PAIR.document())
    yield loop, client
    client.close()
    loop.close()


def _ring(name: str) -> np.ndarray:
    reader = shm.SegmentReader(name)
    reader.next_index = 0
    rows, _, lost = reader.read_new()
    reader.close()
    assert lost == 0
    return rows


def _call(loop: ControlLoop, client: ControlClient, cmd: Command) -> Ack:
    """A command as the loop takes it between two ticks, and its answer."""
    seq = client.send(*cmd)
    loop.run(duration_s=0.005)
    return client.wait(seq, 0.1)


def _run_plan(loop: ControlLoop, client: ControlClient, joint: str | None, seconds: float) -> None:
    """A sine on `joint` (its index in the mailbox), the loop run for `seconds` after it."""
    cmd = client.plan_command(SinePlan(duration_s=seconds - 0.2), "pi-mbpi")
    seq = client.send(*(client.on_joint(cmd, joint) if joint is not None else cmd))
    loop.run(duration_s=seconds)
    assert client.wait(seq, 0.1).applied


def test_each_joint_of_a_live_rig_runs_as_it_runs_alone() -> None:
    """Two uncoupled joints in one loop, a sine on the second: every channel of each joint's samples
    equals the samples of the same joint (plant, model, noise stream) in a loop of its own under the
    same commands, the held first joint included; the segment names the joints and their columns."""
    loop, client = _open(_specs())
    try:
        assert client.seg.joints == ("first", "second") and client.seg.columns[:2] == (
            "first.t_s",
            "first.reference_rad",
        )
        _run_plan(loop, client, "second", 2.0)
        rig_rows = _ring(client.name)
    finally:
        client.close()
        loop.close()
    assert rig_rows.shape[1] == 2 * len(CH)
    for j, spec in enumerate(_specs()):
        alone, alone_client = _open([spec])
        try:
            if j == 1:  # the plan's joint: the same plan; the held one: the same commands (none)
                _run_plan(alone, alone_client, None, 2.0)
            else:
                alone.run(duration_s=2.0)
            rows = _ring(alone_client.name)
        finally:
            alone_client.close()
            alone.close()
        np.testing.assert_array_equal(rig_rows[:, j * len(CH) : (j + 1) * len(CH)], rows)
    second = rig_rows[:, len(CH) :]
    assert np.ptp(second[:, CH["angle_rad"]]) > 0.1 and np.ptp(rig_rows[:, CH["angle_rad"]]) < 0.01


def test_the_compiled_rig_loop_is_the_interpreted_one_sample_for_sample() -> None:
    """Same seeds, the same plan on the first joint: the compiled loop over two simulated joints and
    the interpreted loop over the same drivers' Python read write the same ring, bit for bit."""
    runs = []
    for kind in (SimHardware, PythonSim):
        loop, client = _open(_specs(kind))
        assert (loop._compiled_plants() is not None) == (kind is SimHardware)
        try:
            _run_plan(loop, client, "first", 1.5)
            runs.append(_ring(client.name))
        finally:
            client.close()
            loop.close()
    np.testing.assert_array_equal(runs[0], runs[1])


def test_a_fault_on_one_joint_puts_every_joint_in_the_safe_state_until_a_reset() -> None:
    """The second joint's encoder goes NaN: its supervisor trips, the first joint is tripped with it
    (its controller off, Δp ramped to 0), the state names the joint, the description says which; a
    reset clears both, and a command is refused while tripped."""
    specs = _specs(PythonSim)
    specs[1] = JointSpec("second", GoesNaN(PAIR.joints[1].plant, seed=1, stream=1), PAIR.joints[1].controller_model())
    loop, client = _open(specs)
    try:
        seq = client.send(*client.controller_command("pi-mbpi"))
        loop.run(duration_s=0.5)
        assert client.wait(seq, 0.1).applied
        st, joints = client.state(), client.joint_states()
        assert st["trip_joint"] == 1 and joints[0]["fault"] == joints[1]["fault"] == Fault.SENSOR_NAN
        assert joints[0]["fault_t_s"] == joints[1]["fault_t_s"] and joints[0]["law"] == 0.0
        trip = client.trip()
        assert trip is not None and trip.detail is not None and trip.detail.startswith("joint second: ")
        rows = _ring(client.name)
        assert rows[-1, CH["dp_cmd_kgcm2"]] == 0.0  # the held first joint too is in its safe state
        ack = _call(loop, client, client.on_joint(client.setpoint_command(0.1), "first"))
        assert not ack.applied and ack.reason.startswith("tripped")
        assert _call(loop, client, Command(Cmd.RESET)).applied
        joints = client.joint_states()
        assert joints[0]["fault"] == 0.0 and joints[1]["fault"] == 0.0 and client.state()["trip_joint"] == -1
    finally:
        client.close()
        loop.close()


def test_commands_address_a_joint_by_its_index_and_refuse_one_the_rig_lacks(pair) -> None:
    """Each joint keeps its own presets' gains and controller: a retune of the second leaves the first's;
    a set-point lands on its joint; a joint the rig lacks is refused in the loop, and by the client
    by name before it is sent."""
    loop, client = pair
    tuned = client.on_joint(client.gains_command("pi-mbpi", {"Kp_pos": 7.0}), "second")
    assert _call(loop, client, tuned).applied
    assert _call(loop, client, client.on_joint(client.setpoint_command(0.2), "second")).applied
    g0, g1 = client.seg.read_gains(0), client.seg.read_gains(1)
    idx = client.presets.index("pi-mbpi")
    assert not np.array_equal(g0[2 + idx], g1[2 + idx])  # the second's preset retuned, the first's not
    joints = client.joint_states()
    assert joints[1]["reference_rad"] == 0.2 and joints[0]["reference_rad"] == 0.0
    ack = _call(loop, client, client.setpoint_command(0.1)._replace(joint=2))
    assert not ack.applied and ack.reason == "no such joint in this rig"
    with pytest.raises(ValueError, match="joint: no joint 'third' here; the rig's joints: first, second"):
        client.on_joint(client.setpoint_command(0.1), "third")


def test_the_recorder_writes_every_joint_of_a_rig_run(pair, tmp_path) -> None:
    """A step on the second joint: its run file holds the second's signals as the run's, the first's
    under /joints, the rig and the joint in the metadata, each joint's metrics (the held one's how it
    tracked its reference)."""
    loop, client = pair
    rec = Recorder(client.name, tmp_path)
    seq = client.send(*client.on_joint(client.plan_command(StepPlan(duration_s=2.0), "pi-mbpi"), "second"))
    rec.step()
    loop.run(duration_s=0.01)
    rec.step()  # the run seen started
    loop.run(duration_s=2.1)  # the ring holds 16 s: the recorder follows it after
    assert client.wait(seq, 0.1).applied and client.state()["plan_status"] == shm.PlanStatus.COMPLETED
    for _ in range(5):
        rec.step()
    assert len(rec.written) == 1
    meta, joints = read_joints(run_path(rec.catalog.root, rec.written[0]))
    assert meta.joint == "second" and meta.rig is not None and meta.rig["name"] == "testbed-pair"
    assert meta.plant["J"] == 0.02 and meta.model["J"] == PAIR.joints[1].controller_model().J  # its own
    assert list(joints) == ["first", "second"]
    assert joints["second"]["inertia_kgm2"][0] == pytest.approx(0.02)
    assert joints["first"]["inertia_kgm2"][0] == pytest.approx(PAIR.joints[0].plant.J)
    assert joints["first"]["t_s"][0] == joints["second"]["t_s"][0] == 0.0
    assert abs(joints["second"]["angle_rad"][-1] - joints["second"]["reference_rad"][-1]) < 0.05
    own = {k: v for k, v in meta.metrics.items() if k != "joints"}
    assert set(meta.metrics["joints"]) == {"first", "second"} and meta.metrics["joints"]["second"] == own
    assert own["overshoot_pct"] < 10.0 and meta.metrics["joints"]["first"]["max_abs_error_rad"] < 0.01  # it held


def test_a_stopping_rig_loop_ramps_every_joint_to_its_safe_state() -> None:
    """The second joint held off its rest under pi-mbpi (a Δp of its own), the first off: the stop
    ramps both to Δp 0 before it lets the drivers go (the last sample the ring shows)."""
    loop, client = _open(_specs())
    reader = shm.SegmentReader(client.name)  # mapped: it outlives the segment's removal at the stop
    try:
        for cmd in (client.controller_command("pi-mbpi"), client.setpoint_command(0.5)):
            assert _call(loop, client, client.on_joint(cmd, "second")).applied
        loop.run(duration_s=1.0)
        assert abs(reader.latest()[len(CH) + CH["dp_cmd_kgcm2"]]) > 0.05  # type: ignore[index]
    finally:
        client.close()
        loop.close()
    last = reader.latest()
    assert last is not None and last[CH["dp_cmd_kgcm2"]] == 0.0 and last[len(CH) + CH["dp_cmd_kgcm2"]] == 0.0
    reader.close()


def test_a_controller_that_reads_a_sensor_the_joint_lacks_is_refused() -> None:
    """The second joint has no force sensors: PI-PI (its torque from them) is refused there, as a
    switch and as a plan's controller, while the PI-MBPI (the model's torque from the pressures) is
    taken; the first joint, which has them, takes PI-PI."""
    specs = _specs()
    specs[1] = JointSpec("second", specs[1].hw, specs[1].model, None, None, frozenset({"encoder", "pressure"}))
    loop, client = _open(specs)
    try:
        ack = _call(loop, client, client.on_joint(client.controller_command("pi-pi"), "second"))
        assert not ack.applied and ack.reason.startswith("this controller reads a sensor the joint does not have")
        ack = _call(loop, client, client.on_joint(client.plan_command(StepPlan(), "pi-pi"), "second"))
        assert not ack.applied and "sensor" in ack.reason
        assert _call(loop, client, client.on_joint(client.controller_command("pi-mbpi"), "second")).applied
        assert _call(loop, client, client.controller_command("pi-pi")).applied
        assert client.joint_states()[1]["controller"] == client.presets.index("pi-mbpi")
    finally:
        client.close()
        loop.close()


def test_a_path_drives_several_joints_live_each_from_where_it_holds() -> None:
    """A path over both joints, the second first: each joint follows its own column from where it
    held (the first from its set-point 0.1, not 0), its run the second's; a column beyond its joint's
    limit is refused in the loop; at the end each holds its last waypoint under its own preset."""
    from app.experiments.plans import parse_plan

    specs = _specs()
    specs[0] = JointSpec("first", specs[0].hw, specs[0].model, None, 0.5)  # a tighter limit: 0.45 rad held
    loop, client = _open(specs)
    try:
        for cmd in (client.controller_command("pid"), client.setpoint_command(0.1)):
            assert _call(loop, client, cmd).applied
        loop.run(duration_s=0.5)
        points = [{"t_s": 1.0, "angles_rad": [0.3, -0.2]}, {"t_s": 2.0, "angles_rad": [0.0, 0.3]}]
        path = parse_plan({"kind": "path", "joints": ["second", "first"], "duration_s": 2.5, "waypoints": points})
        start = client.seg.head
        seq = client.send(*client.plan_command(path, "pi-mbpi"))
        loop.run(duration_s=2.6)
        assert client.wait(seq, 0.1).applied
        st, joints = client.state(), client.joint_states()
        assert st["plan_status"] == shm.PlanStatus.COMPLETED and st["plan_joint"] == 1
        assert [j["reference_rad"] for j in joints] == [0.3, 0.0]  # each at its last waypoint
        reader = shm.SegmentReader(client.name)
        reader.next_index = start
        rows, _, _ = reader.read_new()
        reader.close()
        first, second = rows[:, CH["reference_rad"]], rows[:, len(CH) + CH["reference_rad"]]
        begin = int(np.flatnonzero(np.abs(second) > 0.0)[0])  # the plan's first tick
        assert first[begin] == pytest.approx(0.1, abs=1e-6) and second[begin] == pytest.approx(0.0, abs=1e-6)
        k1 = begin + 2000  # plan time 1 s: the first waypoint
        assert second[k1] == pytest.approx(0.3, abs=1e-9) and first[k1] == pytest.approx(-0.2, abs=1e-9)
        far = parse_plan({"kind": "path", "joints": ["second", "first"], "duration_s": 2.0,
                          "waypoints": [{"t_s": 1.0, "angles_rad": [0.3, 0.6]}]})  # fmt: skip
        with pytest.raises(ValueError, match=r"^plan.waypoints: first's angle reaches ±0.6 rad; it must stay within"):
            client.plan_command(far, "pi-mbpi")  # the client says so first; the loop checks it too
        payload = np.concatenate([far.program([1, 0]), np.zeros(client.plan_command(path, "pi-mbpi").payload.size
                                                                 - far.program().size)])  # fmt: skip
        ack = _call(loop, client, Command(Cmd.PLAN, (client.presets.index("pi-mbpi"),), payload, "{}", 1))
        assert not ack.applied and ack.reason == "outside the joint limits"
    finally:
        client.close()
        loop.close()


def test_a_joint_never_starts_on_a_controller_that_reads_a_sensor_it_lacks() -> None:
    specs = _specs()
    specs[1] = JointSpec("second", specs[1].hw, specs[1].model, None, None, frozenset({"encoder", "pressure"}))
    with pytest.raises(ValueError, match=r"^controller: pi-pi reads a sensor joint second does not have$"):
        ControlLoop(specs, name=f"softarm-test-{uuid.uuid4().hex[:8]}", speed=0.0, controller="pi-pi")


def test_rig_wide_commands_are_taken_whatever_joint_word_they_carry_and_a_bad_program_is_refused(
    pair, caplog: pytest.LogCaptureFixture
) -> None:
    """An e-stop and a reset are the rig's: a stale joint word does not stop them. A plan whose kind
    word is not a number is refused as invalid, quietly (no traceback in the log)."""
    loop, client = pair
    assert _call(loop, client, Command(Cmd.ESTOP, joint=7)).applied
    assert client.state()["fault"] != 0.0
    assert _call(loop, client, Command(Cmd.RESET, joint=7)).applied
    cmd = client.plan_command(StepPlan(), "pi-mbpi")
    payload = cmd.payload.copy()
    payload[0] = math.nan  # Prog.KIND
    with caplog.at_level("ERROR"):
        ack = _call(loop, client, cmd._replace(payload=payload))
    assert not ack.applied and ack.reason == "invalid value" and "failed" not in caplog.text


def test_a_path_starts_an_unpowered_joint_from_where_it_is_now() -> None:
    """Held at 0.3 rad, tripped and reset (its controller off, its reference where it was), the joint
    sags back towards rest; a path then starts it from where it is, not from the stale 0.3."""
    from app.experiments.plans import parse_plan

    loop, client = _open(_specs())
    try:
        for cmd in (client.controller_command("pid"), client.setpoint_command(0.3)):
            assert _call(loop, client, cmd).applied
        loop.run(duration_s=1.5)
        assert _call(loop, client, Command(Cmd.ESTOP)).applied
        assert _call(loop, client, Command(Cmd.RESET)).applied
        loop.run(duration_s=2.0)  # off: the muscles pull it back towards 0
        angle = client.latest()["angle_rad"]  # type: ignore[index]
        assert abs(angle) < 0.2
        path = parse_plan({"kind": "path", "duration_s": 1.0, "waypoints": [{"t_s": 0.5, "angles_rad": [0.1]}]})
        assert _call(loop, client, client.plan_command(path, "pi-mbpi")).applied
        assert client.joint_states()[0]["reference_rad"] == pytest.approx(angle, abs=0.01)
    finally:
        client.close()
        loop.close()


def test_the_segment_holds_the_description_of_a_rig_of_twelve_joints_with_every_field() -> None:
    """The largest rig a file may describe (12 joints, every model parameter, calibrations, the longest
    description) fits the segment's header."""
    from app.rigs.model import Rig
    from drivers.params import JointParams

    model = {k: float(v) for k, v in JointParams().model_dump().items()}
    joints = [{"name": f"joint-{i:02d}-{'x' * 20}", "model": model, "calibration": "c" * 128, "noise_stream": i}
              for i in range(12)]  # fmt: skip
    rig = Rig.model_validate({"name": "big", "description": "d" * 2000, "joints": joints})
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    w = shm.SegmentWriter(name, {"rig": rig.document()}, joints=tuple(j.name for j in rig.joints))
    try:
        r = shm.SegmentReader(name)
        assert r.info["rig"]["description"] == "d" * 2000 and len(r.joints) == 12
        r.close()
    finally:
        w.close()
