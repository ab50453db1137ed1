"""The control process as a real process: telemetry over shared memory, commands, crashes."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator

import pytest

from app.control.layout import Fault, Law
from app.rt import shm
from app.rt.client import ControlClient
from drivers.realtime import NO_RT_SPIN_US
from tests.system.procs import SOFTARM, start_control, stop, wait_for

pytestmark = pytest.mark.system


@pytest.fixture
def control() -> Iterator[tuple[subprocess.Popen[bytes], ControlClient]]:
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    proc = start_control(name)
    client = ControlClient(name)
    yield proc, client
    client.close()
    stop(proc)
    shm.segment_path(name).unlink(missing_ok=True)


def test_telemetry_flows_at_2khz_with_a_heartbeat(control) -> None:
    _, client = control
    seg = client.seg
    h0, t0 = seg.head, time.monotonic()
    beat0 = int(seg.header[shm.HeaderWord.HEARTBEAT])
    time.sleep(1.0)
    rate = (seg.head - h0) / (time.monotonic() - t0)
    assert 1500 < rate < 2500  # 2 kHz, on a shared machine
    assert int(seg.header[shm.HeaderWord.HEARTBEAT]) > beat0 and seg.heartbeat_age_s() < 0.1
    stats = client.stats()
    assert stats["ticks"] > 1000 and stats["rate_hz"] == pytest.approx(2000, rel=0.05)


def test_each_command_kind_is_applied_and_acknowledged(control) -> None:
    from app.experiments.plans import StepPlan

    _, client = control
    assert client.set_controller("pi-mbpi").applied
    assert client.state()["law"] == Law.PI_MBPI
    assert client.set_gains("pi-mbpi", {"Kp_pos": 10.0}).applied
    assert client.set_setpoint(0.2).applied
    wait_for(lambda: abs(client.latest()["angle_rad"] - 0.2) < 0.03, timeout_s=10.0)  # type: ignore[index]
    assert client.attach_load(0.8).applied
    wait_for(lambda: abs(client.latest()["inertia_kgm2"] - 0.036) < 1e-4, timeout_s=5.0)  # type: ignore[index]
    assert client.attach_load(0.0).applied
    assert client.set_plant(T_C=0.1).applied
    assert client.record(True, "free-run").applied and client.state()["recording"] == 1.0
    assert client.record(False).applied
    assert client.start_plan(StepPlan(steps=[(0.1, 0.0)], duration_s=0.5), "pi-mbpi", run_id="r1").applied
    assert client.state()["plan_active"] == 1.0
    assert client.abort_plan().applied
    assert client.set_controller("torque").applied and client.set_torque(0.3).applied
    ack = client.estop()
    assert ack.applied
    st = client.state()
    assert st["fault"] == Fault.ESTOP and st["law"] == Law.OFF
    refused = client.set_setpoint(0.1, check=False)
    assert not refused.applied and "tripped" in refused.reason
    assert client.reset().applied and client.state()["fault"] == 0.0
    # Applied within one outer tick (5 ms) of the loop's time; the client saw it at once.
    t_send = time.monotonic()
    ack = client.set_controller("pid-zn")
    assert time.monotonic() - t_send < 0.5


def test_a_reader_killed_mid_read_harms_nothing(control) -> None:
    proc, client = control
    code = f"from app.rt import shm\nr = shm.SegmentReader({client.name!r})\nwhile True:\n    r.read_new()\n"
    reader = subprocess.Popen([sys.executable, "-c", code])
    time.sleep(1.5)
    reader.kill()
    reader.wait(10)
    h = client.seg.head
    time.sleep(0.2)
    assert client.seg.head > h and proc.poll() is None
    assert shm.segment_path(client.name).exists()


def test_a_killed_control_process_leaves_a_stale_segment_that_a_new_one_replaces() -> None:
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    proc = start_control(name)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    stale = shm.SegmentReader(name)
    assert not stale.writer_alive()
    assert stale.info["spin_us"] == 100.0  # --no-rt's default: the loop spins the last 0.1 ms only
    stale.close()
    proc2 = start_control(name, "--spin-us", "30")
    try:
        fresh = shm.SegmentReader(name)
        assert fresh.writer_pid == proc2.pid and fresh.writer_alive()
        assert fresh.read_state()["law"] == Law.OFF  # restarted in the safe state
        assert fresh.info["spin_us"] == 30.0
        fresh.close()
    finally:
        stop(proc2)
    assert not shm.segment_path(name).exists()  # a clean stop leaves no segment


def test_sigterm_stops_cleanly_in_the_safe_state(control) -> None:
    proc, client = control
    client.set_controller("pi-mbpi")
    client.set_setpoint(0.3)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(20) == 0
    assert not shm.segment_path(client.name).exists()


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("setpriv") is None, reason="needs root and util-linux's setpriv")
def test_where_sched_fifo_is_refused_the_loop_says_so_once_and_spins_for_a_normal_priority(tmp_path) -> None:
    """`softarm control` asked for its real-time settings (the default) in a process without
    CAP_SYS_NICE (a container without it, a user without rtprio): SCHED_FIFO is refused, the
    log says so in one line, and the loop spins for the priority it got (100 µs), not for the one
    it asked for (400 µs: most of a core, taken from the machine's other processes)."""
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    log = tmp_path / "control.log"
    with log.open("wb") as err:
        proc = subprocess.Popen(["setpriv", "--bounding-set=-sys_nice", SOFTARM, "control", "--name", name],
                                stderr=err)  # fmt: skip
    try:
        seg = wait_for(lambda: _segment_of(name, proc), timeout_s=60.0)
        wait_for(lambda: seg.read_stats()["ticks"] > 2000, timeout_s=30.0)
        assert seg.info["spin_us"] == NO_RT_SPIN_US
        stats = seg.read_stats()
        assert stats["rt_fifo"] == 0.0 and stats["rt_affinity"] == 1.0 and stats["rt_mlock"] == 1.0
        seg.close()
    finally:
        stop(proc)
    lines = log.read_text().splitlines()
    refused = [line for line in lines if "SCHED_FIFO" in line]
    assert len(refused) == 1 and "normal priority" in refused[0], lines


def _segment_of(name: str, proc: subprocess.Popen[bytes]) -> shm.SegmentReader | None:
    """The segment `proc` publishes, once it does (None before)."""
    assert proc.poll() is None, "the control process died"
    try:
        seg = shm.SegmentReader(name)
    except shm.SegmentError:
        return None
    if seg.writer_pid != proc.pid:
        seg.close()
        return None
    return seg


def test_a_device_that_does_not_answer_is_one_line_exit_2_and_leaves_nothing() -> None:
    """`softarm control --driver testbed` where nothing answers: one line naming the address and
    what to check, exit status 2, no segment left and its lock free (the same start works again
    once a device answers)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:  # a UDP port nobody reads
        sock.bind(("127.0.0.1", 0))
        addr = f"127.0.0.1:{sock.getsockname()[1]}"
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    for _ in range(2):  # the second start is not refused as holding the segment or the rig
        out = subprocess.run([SOFTARM, "control", "--no-rt", "--name", name, "--driver", "testbed",
                              "--testbed-addr", addr], capture_output=True, text=True, timeout=120)  # fmt: skip
        lines = out.stderr.splitlines()
        assert out.returncode == 2 and len(lines) == 1, out.stderr
        assert lines[0].startswith(f"softarm: error: driver testbed: no testbed answers at {addr} ("), lines
        assert not shm.segment_path(name).exists()


def test_the_control_process_runs_every_joint_of_its_rig(tmp_path) -> None:
    """--rig testbed-pair: the simulator runs both joints (each its J in its samples), each joint's
    controller on its own model, a command addresses the second; a lab's rig file works the same,
    and the loop holds its joint's tighter angle limit (less the margin). --joint is refused."""
    from app.rigs.store import load_rig

    pair = load_rig("testbed-pair", None)
    lab = tmp_path / "lab.yaml"
    lab.write_text("name: lab\njoints: [{name: wrist, plant: {J: 0.012}, model: {J: 0.013}, angle_limit_rad: 0.5}]\n")
    out = subprocess.run([SOFTARM, "control", "--rig", "testbed-pair", "--joint", "second", "--name", "x"],
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert out.returncode == 2 and out.stderr.startswith("softarm: error: --joint: the control process runs every")
    for extra in (("--rig", "testbed-pair"), ("--rig", str(lab))):
        name = f"softarm-test-{uuid.uuid4().hex[:8]}"
        proc = start_control(name, *extra)
        client = ControlClient(name)
        try:
            if extra[1] == "testbed-pair":
                assert client.seg.joints == ("first", "second")
                for j, joint in enumerate(pair.joints):
                    model, _ = client.model_in_force(j)
                    assert model == joint.controller_model()
                    assert client.latest(j)["inertia_kgm2"] == pytest.approx(joint.plant.J)  # type: ignore[index]
                    assert client.joint_states()[j]["angle_limit_rad"] == pytest.approx(
                        joint.plant.angle_limit_rad - 0.05
                    )
                second = client.on_joint(client.setpoint_command(1.62), "second")  # beyond the first's limit
                assert client.wait(client.send(*client.controller_command("pid")._replace(joint=1)), 2.0).applied
                assert client.wait(client.send(*second), 2.0).applied
                assert client.joint_states()[1]["reference_rad"] == pytest.approx(1.62)
                assert client.joint_states()[0]["reference_rad"] == 0.0
                continue
            model, _ = client.model_in_force()
            assert model.J == 0.013 and client.latest()["inertia_kgm2"] == pytest.approx(0.012)  # type: ignore[index]
            assert client.seg.info["angle_limit_rad"] == pytest.approx(0.45)  # 0.5 less the margin
            assert client.set_controller("pi-mbpi").applied
            ack = client.wait(client.send(*client.setpoint_command(0.48)), 2.0)
            assert not ack.applied and "outside the joint limits" in ack.reason
        finally:
            client.close()
            stop(proc)
            shm.segment_path(name).unlink(missing_ok=True)
