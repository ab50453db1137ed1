"""The testbed driver: its bookkeeping against a scripted peer, and the real I/O path against the emulator.

The system tests start `python -m drivers.testbed.emulator` as a subprocess and run the
driver at 2 kHz on loopback, as the control loop would. Timing on a shared machine is
noisy: they assert what the protocol promises with generous bounds, and print the round trip.
"""

from __future__ import annotations

import errno
import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from drivers.protocol import N_SENSORS, FaultKind, Hardware, S, Status, capabilities, new_sensor_frame
from drivers.testbed.driver import LINK_FAULT_KIND, LinkFault, TestbedHardware
from drivers.testbed.emulator import DIE_EXIT_CODE, EmulatorFaults, TestbedEmulator, build_parser
from drivers.testbed.link import warm_up
from drivers.testbed.process import EmulatorProcess
from drivers.testbed.protocol import (
    COMMAND_SIZE,
    DEVICE_CMD_TIMEOUT_S,
    DEVICE_PERIOD_S,
    Command,
    CommandFlag,
    DeviceFlag,
    Sensor,
    pack_command,
    pack_sensor,
    unpack_command,
)

# Serial (make test): the driver at 2 kHz against the emulator over loopback is this machine's timing,
# asserted with bounds that hold on two cores, not beside a second pytest worker.
pytestmark = pytest.mark.serial

REPO = Path(__file__).resolve().parents[2]
PERIOD_S = 0.0005  # the paper's 2 kHz control period
PERIOD_NS = 500_000
RAD_PER_COUNT = 2.0 * math.pi / 8000
SPIN_NS = 200_000  # sleep until this close to a deadline, then spin

Vec = npt.NDArray[np.float64]


# -- a scripted peer: the device's side of the socket, driven by the test -----------------


class FakeDevice:
    """A UDP socket standing in for the device: the test decides every datagram it sends."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.addr: tuple[str, int] = self.sock.getsockname()
        self.client: tuple[str, int] | None = None
        self.session = 0
        self.seq = 0  # the device's datagram counter

    def recv_command(self, timeout_s: float = 2.0) -> Command:
        self.sock.settimeout(timeout_s)
        data, self.client = self.sock.recvfrom(2048)
        assert len(data) == COMMAND_SIZE
        cmd = unpack_command(data)
        self.session = cmd.session
        return cmd

    def sensor(self, seq: int, ack: int, counts: int = 0, flags: int = 0, **fields: float) -> bytes:
        values = {"p1_kgcm2": 3.0, "p2_kgcm2": 3.0, "f1_n": 50.0, "f2_n": 50.0, "dp_applied_kgcm2": 0.0, **fields}
        return pack_sensor(
            Sensor(
                session=self.session,
                seq=seq,
                ack_seq=ack,
                device_t_ns=seq * 500_000,
                encoder_counts=counts,
                flags=flags,
                **values,
            )
        )

    def send(self, data: bytes) -> None:
        assert self.client is not None
        self.sock.sendto(data, self.client)

    def answer(self, cmd: Command, flags: int = 0) -> None:
        """Send the next sensor datagram, acknowledging `cmd`."""
        self.seq += 1
        if cmd.flags & CommandFlag.SAFE_STATE:
            flags |= DeviceFlag.SAFE_STATE
        self.send(self.sensor(self.seq, cmd.seq, flags=flags))

    def answer_handshakes(self, n: int) -> threading.Thread:
        """In a thread: acknowledge the next n commands at once (configure's and activate's handshakes)."""

        def run() -> None:
            for _ in range(n):
                self.answer(self.recv_command())

        th = threading.Thread(target=run, daemon=True)
        th.start()
        return th

    def drain(self) -> list[Command]:
        """Every command waiting in the socket."""
        self.sock.settimeout(0.0)
        cmds = []
        try:
            while True:
                cmds.append(unpack_command(self.sock.recv(2048)))
        except BlockingIOError:
            pass
        return cmds

    def close(self) -> None:
        self.sock.close()


@pytest.fixture(scope="module", autouse=True)
def compiled_link() -> None:
    """The link's machine code compiled (or loaded) before any test times a handshake."""
    warm_up()


@pytest.fixture
def peer() -> Iterator[FakeDevice]:
    dev = FakeDevice()
    yield dev
    dev.close()


def _connected(peer: FakeDevice, timeout_s: float) -> Iterator[TestbedHardware]:
    hw = TestbedHardware(peer.addr, timeout_s=timeout_s, connect_timeout_s=2.0)
    th = peer.answer_handshakes(2)
    assert hw.configure() == Status.OK
    assert hw.activate() == Status.OK
    th.join(2.0)
    assert not th.is_alive()
    yield hw
    hw.close()


@pytest.fixture
def driver(peer: FakeDevice) -> Iterator[TestbedHardware]:
    """A TestbedHardware connected to the scripted peer, configured and active (5 ms timeout)."""
    yield from _connected(peer, 0.005)


@pytest.fixture
def patient_driver(peer: FakeDevice) -> Iterator[TestbedHardware]:
    """The same with a 1 s link timeout: for tests about what is read, not when (a shared machine
    can stall a test longer than 5 ms between its sends and its read)."""
    yield from _connected(peer, 1.0)


# -- the Protocol and the lifecycle -------------------------------------------------------


def test_satisfies_the_protocol() -> None:
    hw = TestbedHardware(("127.0.0.1", 9))
    assert isinstance(hw, Hardware)
    assert hw.name == "testbed" and hw.simulated is False


def test_an_override_of_the_links_io_is_never_bypassed_by_the_compiled_loop() -> None:
    """The compiled loop calls the link's compiled read and write itself, so a driver whose read,
    write or poll is overridden (a subclass, or patched on the instance) is not offered to it."""

    class LoggedRead(TestbedHardware):
        def read(self, t_s: float, period_s: float, out: npt.NDArray[np.float64]) -> Status:
            return super().read(t_s, period_s, out)

    class Polled(TestbedHardware):
        def poll(self) -> int:
            return super().poll()

    addr = ("127.0.0.1", 9)
    plain = TestbedHardware(addr)
    assert plain.compiled_link() is plain.link and capabilities(plain).compiled_link is plain
    assert capabilities(LoggedRead(addr)).compiled_link is None and Polled(addr).compiled_link() is None
    patched = TestbedHardware(addr)
    patched.write = lambda t_s, period_s, dp: Status.OK  # type: ignore[method-assign]
    assert patched.compiled_link() is None
    assert len(plain.link_fault_kinds) == len(LinkFault)


def test_a_refused_send_is_counted_with_its_errno(peer: FakeDevice) -> None:
    """The device's port closed: the kernel's ICMP error comes back on the socket, and the link
    counts it with the errno (ECONNREFUSED), as it once logged it."""
    hw = TestbedHardware(peer.addr, timeout_s=0.05)
    answering = threading.Thread(target=lambda: peer.answer(peer.recv_command(60.0)))  # a cold cache compiles first
    answering.start()
    assert hw.configure() == Status.OK
    answering.join()
    peer.sock.close()
    for _ in range(3):
        hw._send(0.0, 0)
        time.sleep(0.005)
        hw.poll()
    stats = hw.stats()
    hw.close()
    assert stats.link_errors >= 1 and stats.last_errno == errno.ECONNREFUSED, stats


def test_capabilities_are_the_links_not_the_simulators() -> None:
    hw = TestbedHardware(("127.0.0.1", 9), timeout_s=0.02)
    caps = capabilities(hw)
    assert caps.names() == ["link_timeout", "faults", "explains", "link_counters", "round_trips", "compiled_link"]
    assert caps.link_timeout is not None and caps.link_timeout.timeout_s == 0.02
    assert caps.faults is not None and caps.faults.fault_kind == FaultKind.NONE


def test_every_link_fault_has_a_kind() -> None:
    """The loop trips on the kind: a new LinkFault without one would fail here, not at a trip."""
    assert set(LINK_FAULT_KIND) == set(LinkFault)
    timeouts = {f for f, kind in LINK_FAULT_KIND.items() if kind == FaultKind.LINK_TIMEOUT}
    assert timeouts == {LinkFault.RX_TIMEOUT, LinkFault.ACK_TIMEOUT}


def test_read_and_write_refuse_before_activate(peer: FakeDevice) -> None:
    hw = TestbedHardware(peer.addr)
    out = new_sensor_frame()
    assert hw.read(0.0, PERIOD_S, out) == Status.ERROR
    assert hw.write(0.0, PERIOD_S, 0.5) == Status.ERROR
    assert hw.last_fault == LinkFault.INACTIVE and hw.fault_kind == FaultKind.DEVICE
    assert np.all(np.isnan(out))
    assert hw.activate() == Status.ERROR  # not configured


def test_configure_fails_when_nobody_answers(peer: FakeDevice) -> None:
    hw = TestbedHardware(peer.addr, connect_timeout_s=0.1)
    t0 = time.perf_counter()
    assert hw.configure() == Status.ERROR
    assert time.perf_counter() - t0 < 1.0
    cmds = peer.drain()  # it pinged: safe-state commands, resent while unanswered
    assert len(cmds) >= 2
    assert all(c.flags & CommandFlag.SAFE_STATE and c.dp_kgcm2 == 0.0 for c in cmds)
    assert [c.seq for c in cmds] == list(range(1, len(cmds) + 1))


def test_configure_starts_a_new_session_each_time(peer: FakeDevice) -> None:
    hw = TestbedHardware(peer.addr, connect_timeout_s=2.0)
    sessions = []
    for _ in range(2):
        th = peer.answer_handshakes(1)
        assert hw.configure() == Status.OK
        th.join(2.0)
        sessions.append(hw.session)
    hw.close()
    assert sessions[0] != sessions[1] and 0 not in sessions


# -- reading: the frame, and the packet-order bookkeeping ---------------------------------


def test_read_fills_the_frame_from_the_newest_datagram(driver: TestbedHardware, peer: FakeDevice) -> None:
    out = new_sensor_frame()
    assert driver.read(0.0, PERIOD_S, out) == Status.NO_DATA  # nothing since activate
    assert np.all(np.isnan(out))
    peer.send(peer.sensor(10, 2, counts=100, p1_kgcm2=2.0))
    peer.send(peer.sensor(11, 2, counts=-400, p1_kgcm2=2.5, p2_kgcm2=3.5, f1_n=80.0, f2_n=120.0))
    time.sleep(0.001)
    assert driver.read(0.0, PERIOD_S, out) == Status.OK
    assert out[S.ANGLE] == pytest.approx(-400 * RAD_PER_COUNT) == -math.pi / 10.0
    assert (out[S.P1], out[S.P2], out[S.F1], out[S.F2]) == (2.5, 3.5, 80.0, 120.0)
    assert out[S.DEVICE_T] == pytest.approx(11 * 0.0005)
    assert math.isnan(out[S.ANGLE_TRUE])
    assert driver.read(0.0, PERIOD_S, out) == Status.NO_DATA  # the frame keeps the last values
    assert out[S.P1] == 2.5


def test_encoder_steps_are_configurable(peer: FakeDevice) -> None:
    hw = TestbedHardware(peer.addr, steps_per_turn=4096, connect_timeout_s=2.0)
    th = peer.answer_handshakes(2)
    assert hw.configure() == Status.OK and hw.activate() == Status.OK
    th.join(2.0)
    peer.send(peer.sensor(5, 2, counts=1024))
    time.sleep(0.001)
    out = new_sensor_frame()
    assert hw.read(0.0, PERIOD_S, out) == Status.OK
    assert out[S.ANGLE] == pytest.approx(math.pi / 2.0)
    hw.close()


def test_gaps_duplicates_and_reordering_are_counted(driver: TestbedHardware, peer: FakeDevice) -> None:
    out = new_sensor_frame()
    # The handshakes used device seqs 1 and 2. Then: 3, 4, 4 (dup), 8 (5–7 missing), 6 (late
    # arrival: out of order), 6 (dup), 9, 2 (an old dup), 5 (out of order).
    for seq in (3, 4, 4, 8, 6, 6, 9, 2, 5):
        peer.send(peer.sensor(seq, 2, counts=seq))
    time.sleep(0.002)
    assert driver.read(0.0, PERIOD_S, out) == Status.OK
    assert out[S.ANGLE] == pytest.approx(9 * RAD_PER_COUNT)  # the newest, not the last to arrive
    s = driver.stats()
    assert (s.rx, s.lost, s.duplicate, s.out_of_order) == (9, 1, 3, 2)  # 7 never came
    assert (s.malformed, s.foreign, s.late) == (0, 0, 0)
    # Older than the newest: counted, never used.
    peer.send(peer.sensor(7, 2, counts=7))
    time.sleep(0.001)
    assert driver.read(0.0, PERIOD_S, out) == Status.NO_DATA
    assert out[S.ANGLE] == pytest.approx(9 * RAD_PER_COUNT)
    s = driver.stats()
    assert (s.lost, s.out_of_order) == (0, 3)


def test_malformed_foreign_and_strangers_are_ignored(patient_driver: TestbedHardware, peer: FakeDevice) -> None:
    driver = patient_driver
    out = new_sensor_frame()
    good = peer.sensor(3, 2, counts=3)
    peer.send(good[:-1])  # short
    peer.send(good + b"\0")  # long
    peer.send(b"XXXX" + good[4:])  # magic
    peer.send(good[:4] + b"\x02" + good[4 + 1 :])  # version
    peer.session ^= 1
    peer.send(peer.sensor(4, 2, counts=4))  # another session
    peer.session ^= 1
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:  # another address: the kernel drops it
        assert peer.client is not None
        stranger.sendto(peer.sensor(5, 2, counts=5), peer.client)
    time.sleep(0.002)
    assert driver.read(0.0, PERIOD_S, out) == Status.NO_DATA
    s = driver.stats()
    assert (s.rx, s.malformed, s.foreign) == (0, 4, 1)
    peer.send(good)
    time.sleep(0.001)
    assert driver.read(0.0, PERIOD_S, out) == Status.OK and out[S.ANGLE] == pytest.approx(3 * RAD_PER_COUNT)


# -- timeouts, acknowledgements, round trips -----------------------------------------------


def test_silence_longer_than_the_timeout_is_an_error(driver: TestbedHardware, peer: FakeDevice) -> None:
    out = new_sensor_frame()
    assert driver.read(0.0, PERIOD_S, out) == Status.NO_DATA
    time.sleep(0.008)
    assert driver.read(0.0, PERIOD_S, out) == Status.ERROR
    assert driver.last_fault == LinkFault.RX_TIMEOUT and driver.fault_kind == FaultKind.LINK_TIMEOUT
    peer.send(peer.sensor(3, 2))  # the link is back
    time.sleep(0.001)
    assert driver.read(0.0, PERIOD_S, out) == Status.OK


def test_an_unacknowledged_command_is_an_error_after_the_timeout(driver: TestbedHardware, peer: FakeDevice) -> None:
    out = new_sensor_frame()
    assert driver.write(0.0, PERIOD_S, 0.5) == Status.OK
    cmd = peer.recv_command()
    assert cmd.dp_kgcm2 == 0.5 and cmd.flags == 0 and cmd.seq == driver.stats().sent_seq
    # The device keeps streaming but acknowledges only the older command (a slow link).
    deadline = time.perf_counter() + 0.010
    statuses = []
    while time.perf_counter() < deadline:
        peer.send(peer.sensor(peer.seq + 1, cmd.seq - 1))
        peer.seq += 1
        time.sleep(0.0005)
        statuses.append(driver.read(0.0, PERIOD_S, out))
    assert statuses[0] == Status.OK
    assert statuses[-1] == Status.ERROR and driver.last_fault == LinkFault.ACK_TIMEOUT
    assert driver.fault_kind == FaultKind.LINK_TIMEOUT
    assert driver.stats().late > 0
    time.sleep(0.002)
    peer.answer(cmd)  # the acknowledgement, at last
    time.sleep(0.001)
    assert driver.read(0.0, PERIOD_S, out) == Status.OK
    s = driver.stats()
    assert s.acked_seq == cmd.seq and s.rtt_count == 1
    assert 0.010 < s.rtt_last_s < 1.0
    assert driver.round_trips_s().tolist() == [s.rtt_last_s]


def test_round_trips_are_recorded_per_acknowledged_command(driver: TestbedHardware, peer: FakeDevice) -> None:
    out = new_sensor_frame()
    for k in range(5):
        assert driver.write(0.0, PERIOD_S, 0.1 * k) == Status.OK
        cmd = peer.recv_command()
        time.sleep(0.001)
        peer.answer(cmd)
        peer.answer(cmd)  # a second datagram acknowledging the same command adds no sample
        time.sleep(0.0005)
        assert driver.read(0.0, PERIOD_S, out) == Status.OK
    rtt = driver.round_trips_s()
    assert rtt.shape == (5,)
    assert np.all((rtt > 0.001) & (rtt < 0.5))
    assert driver.stats().rtt_count == 5


def test_round_trip_ring_keeps_the_newest() -> None:
    hw = TestbedHardware(("127.0.0.1", 9), rtt_capacity=4)
    for k in range(10):
        hw._record_rtt(float(k))
    assert hw.round_trips_s().tolist() == [6.0, 7.0, 8.0, 9.0]
    assert hw.stats().rtt_count == 10


def test_device_safe_state_is_an_error(driver: TestbedHardware, peer: FakeDevice) -> None:
    out = new_sensor_frame()
    peer.send(peer.sensor(3, 2, flags=DeviceFlag.SAFE_STATE | DeviceFlag.CMD_TIMEOUT))
    time.sleep(0.001)
    assert driver.read(0.0, PERIOD_S, out) == Status.ERROR
    assert driver.last_fault == LinkFault.DEVICE_SAFE_STATE
    assert driver.fault_kind == FaultKind.DEVICE  # the device's own timeout: a driver error, not the link's
    assert driver.device_flags == DeviceFlag.SAFE_STATE | DeviceFlag.CMD_TIMEOUT


def test_non_finite_command_sends_the_safe_state(driver: TestbedHardware, peer: FakeDevice) -> None:
    assert driver.write(0.0, PERIOD_S, math.nan) == Status.ERROR
    assert driver.last_fault == LinkFault.BAD_COMMAND
    cmd = peer.recv_command()
    assert cmd.dp_kgcm2 == 0.0 and cmd.flags & CommandFlag.SAFE_STATE


@pytest.mark.parametrize(("dp", "sent"), [(5.0, 2.0), (-2.5, -2.0), (1.99, 1.99), (-math.inf, 0.0), (math.nan, 0.0)])
def test_no_command_leaves_the_valves_range(driver: TestbedHardware, peer: FakeDevice, dp: float, sent: float) -> None:
    """Whatever the caller computed, the device is sent at most ±2 kg/cm², and 0 for a non-finite Δp."""
    driver.write(0.0, PERIOD_S, dp)
    assert peer.recv_command().dp_kgcm2 == pytest.approx(sent)


def test_deactivate_requests_and_confirms_the_safe_state(driver: TestbedHardware, peer: FakeDevice) -> None:
    th = peer.answer_handshakes(1)  # answers the first safe-state command
    assert driver.deactivate() == Status.OK
    th.join(2.0)
    cmds = peer.drain()
    assert all(c.flags & CommandFlag.SAFE_STATE and c.dp_kgcm2 == 0.0 for c in cmds)
    assert driver.active is False
    assert driver.read(0.0, PERIOD_S, new_sensor_frame()) == Status.ERROR


def test_deactivate_reports_an_unconfirmed_safe_state(driver: TestbedHardware, peer: FakeDevice) -> None:
    t0 = time.perf_counter()
    assert driver.deactivate() == Status.ERROR  # the peer says nothing
    assert time.perf_counter() - t0 < 1.0
    cmds = peer.drain()
    assert len(cmds) >= 3 and all(c.flags & CommandFlag.SAFE_STATE for c in cmds)


def test_emulator_options() -> None:
    args = build_parser().parse_args(
        ["--port", "0", "--drop-rate", "0.1", "--delay-ms", "20", "--freeze-encoder-at", "1", "--die-at", "2"]
    )
    assert (args.port, args.drop_rate, args.delay_ms, args.freeze_encoder_at, args.die_at) == (0, 0.1, 20.0, 1.0, 2.0)
    with pytest.raises(ValueError, match="drop_rate"):
        EmulatorFaults(drop_rate=1.5)
    with pytest.raises(ValueError, match="die_at_s"):
        EmulatorFaults(die_at_s=-1.0)
    assert build_parser().parse_args([]).cmd_timeout_ms == 50.0  # the device's
    assert build_parser().parse_args(["--cmd-timeout-ms", "250"]).cmd_timeout_ms == 250.0
    for bad in (0.0, float("nan"), 20_000.0):
        with pytest.raises(ValueError, match="--cmd-timeout-ms"):
            TestbedEmulator(port=0, cmd_timeout_s=bad * 1e-3)


def test_the_emulator_counts_the_gaps_between_commands_by_their_arrival(emulator: EmulatorFactory) -> None:
    """What the device saw, by the kernel's arrival stamps: a 40 ms silence between two commands of
    a session is a gap (≥ 5 and ≥ 20 ms, not ≥ 50), below the device's timeout (no safe state); the
    silence after the session's last command is its end, no gap; its counters come on stopping."""
    emu = emulator()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.connect(emu.addr)
        seq = 0

        def burst(n: int, flags: int = 0) -> None:
            nonlocal seq
            for _ in range(n):
                seq += 1
                sock.send(pack_command(Command(session=7, seq=seq, dp_kgcm2=0.1, flags=flags)))
                time.sleep(0.0005)

        burst(20)
        time.sleep(0.040)
        burst(20, int(CommandFlag.SAFE_STATE))  # the host parks the device, as deactivate() does
        time.sleep(0.300)  # the end of the session: no command follows
    counters = emu.proc.stop()
    assert counters is not None and counters["sessions"] == 1 and counters["commands"] == 40
    assert counters["cmd_gaps_20ms"] >= 1 and counters["cmd_gaps_50ms"] == 0, counters
    assert 40.0 <= counters["cmd_gap_max_ms"] < 50.0, counters  # a sender stalled 10 ms more would fail this
    assert counters["cmd_timeouts"] == 0 and counters["idle_timeouts"] == 1, counters  # parked, then silent


def test_the_devices_command_timeout_is_the_emulators_option() -> None:
    """No command for 100 ms: the device's 50 ms timeout falls to the safe state; 250 ms holds on.
    After the host's own safe-state request the same silence is a parked device, counted apart."""
    for timeout_s, safe in ((DEVICE_CMD_TIMEOUT_S, True), (0.25, False)):
        for parked in (False, True):
            emu = TestbedEmulator(port=0, cmd_timeout_s=timeout_s)
            emu.plant.configure()
            emu.plant.activate()
            emu._last_cmd_ns = 0  # the last command, 100 ms before this tick
            emu._cmd_dp, emu._cmd_flags = 0.5, int(CommandFlag.SAFE_STATE) if parked else 0
            emu._tick(100_000_000, drain=False)
            c = emu.counters
            assert (c.cmd_timeouts, c.idle_timeouts) == ((0, int(safe)) if parked else (int(safe), 0))


# -- against the emulator, in real time -----------------------------------------------------


@dataclass
class Emulator:
    proc: EmulatorProcess
    log_path: Path
    drivers: list[TestbedHardware]

    @property
    def addr(self) -> tuple[str, int]:
        host, _, port = self.proc.addr.rpartition(":")
        return (host, int(port))

    def log(self) -> str:
        return self.log_path.read_text(encoding="utf-8", errors="replace")


EmulatorFactory = Callable[..., Emulator]


@pytest.fixture
def emulator(tmp_path: Path) -> Iterator[EmulatorFactory]:
    """start(*options): an emulator subprocess on a free loopback port, stopped at teardown."""
    procs: list[EmulatorProcess] = []
    drivers: list[TestbedHardware] = []  # closed at teardown, whatever a failing test left open

    def start(*options: str) -> Emulator:
        log_path = tmp_path / f"emulator{len(procs)}.log"
        with log_path.open("wb") as log:  # --duration: never outlives a broken test for long
            proc = EmulatorProcess("--duration", "60", *options, log=log)
        procs.append(proc)
        return Emulator(proc, log_path, drivers)

    yield start
    for hw in drivers:
        hw.close()
    for proc in procs:
        proc.stop(5.0)


@dataclass
class Trace:
    """What the loop saw: per tick, the host time of the read (s since the start), its status, the frame."""

    t_s: Vec
    status: npt.NDArray[np.int64]
    frames: Vec
    writes: npt.NDArray[np.int64]

    def ok(self) -> npt.NDArray[np.bool_]:
        return self.status == Status.OK

    def count(self, status: Status) -> int:
        return int(np.sum(self.status == status))


RARE = 0.02
"""The share of ticks a test not about timing tolerates as ERROR or late: a busy machine can
stall either process for longer than the driver's timeout now and then."""


def assert_rarely(n_events: int, trace: Trace, what: str) -> None:
    assert n_events <= RARE * trace.status.size, f"{what}: {n_events} of {trace.status.size} ticks"


def run_loop(
    hw: TestbedHardware,
    dp: Callable[[float], float],
    duration_s: float,
    poll: bool = False,
    stop: Callable[[int, Status, Vec], bool] | None = None,
) -> Trace:
    """The control loop's I/O at a fixed 2 kHz on absolute deadlines: read, then write Δp(t).

    With poll=True the wait between ticks spins on hw.poll(), so arrivals (the round trips)
    are timed finer than a period; otherwise it sleeps, then spins. `stop(k, status, frame)`
    may end the run early (for runs timed by the device's clock, which a busy machine slows).
    """
    n = round(duration_s / PERIOD_S)
    t_s, frames = np.empty(n), np.empty((n, N_SENSORS))
    status, writes = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    out = new_sensor_frame()
    t0_ns = time.perf_counter_ns()
    for k in range(n):
        deadline_ns = t0_ns + k * PERIOD_NS
        while (remaining_ns := deadline_ns - time.perf_counter_ns()) > 0:
            if poll:
                hw.poll()
            elif remaining_ns > SPIN_NS:
                time.sleep((remaining_ns - SPIN_NS) * 1e-9)
        t_s[k] = (time.perf_counter_ns() - t0_ns) * 1e-9
        st = hw.read(k * PERIOD_S, PERIOD_S, out)
        status[k] = st
        frames[k] = out
        writes[k] = hw.write(k * PERIOD_S, PERIOD_S, dp(k * PERIOD_S))
        if stop is not None and stop(k, st, out):
            n = k + 1
            break
    return Trace(t_s[:n], status[:n], frames[:n], writes[:n])


def device_time_reaches(t_end_s: float) -> Callable[[int, Status, Vec], bool]:
    """A stop condition: the device's clock (in the frame) has reached t_end_s."""
    return lambda k, status, out: bool(out[S.DEVICE_T] >= t_end_s)


def connect(emu: Emulator, timeout_s: float = 0.005) -> TestbedHardware:
    hw = TestbedHardware(emu.addr, timeout_s=timeout_s)
    emu.drivers.append(hw)
    assert hw.configure() == Status.OK, emu.log()
    assert hw.activate() == Status.OK, emu.log()
    return hw


def report_round_trips(capsys: pytest.CaptureFixture[str], label: str, rtt_s: Vec) -> None:
    p50, p99 = np.percentile(rtt_s, [50, 99]) * 1e3
    with capsys.disabled():
        print(
            f"\n[testbed loopback, {label}] round trip over {rtt_s.size} commands: "
            f"p50 {p50:.3f} ms, p99 {p99:.3f} ms, max {rtt_s.max() * 1e3:.3f} ms"
        )


def step_plan(t_s: float) -> float:
    """Δp: 0, then +0.5 kg/cm² from 0.25 s, then −0.5 kg/cm² from 1.5 s."""
    return 0.0 if t_s < 0.25 else 0.5 if t_s < 1.5 else -0.5


@pytest.mark.system
def test_loopback_at_2khz_without_faults(emulator: EmulatorFactory, capsys: pytest.CaptureFixture[str]) -> None:
    emu = emulator()
    # A 20 ms timeout: this test is about the data and the counters, not this machine's jitter.
    hw = connect(emu, timeout_s=0.020)
    trace = run_loop(hw, step_plan, 3.0, poll=True)
    stats = hw.stats()
    report_round_trips(capsys, "polled between ticks", hw.round_trips_s())
    assert hw.deactivate() == Status.OK, emu.log()

    assert set(trace.writes.tolist()) == {Status.OK}
    assert (stats.lost, stats.duplicate, stats.out_of_order) == (0, 0, 0), stats
    assert_rarely(trace.count(Status.ERROR), trace, "ERROR reads")
    assert_rarely(stats.late, trace, "late datagrams")
    assert (stats.malformed, stats.foreign, stats.link_errors) == (0, 0, 0), stats
    # One sample per device tick; a busy machine slows the emulator's clock (it re-bases), so
    # only a generous share is asserted.
    assert stats.tx == trace.status.size and stats.rx > 0.3 * trace.status.size, stats
    assert trace.count(Status.OK) > 0.3 * trace.status.size

    f = trace.frames[trace.ok()]
    t = trace.t_s[trace.ok()]
    angle, dp_meas = f[:, S.ANGLE], f[:, S.P2] - f[:, S.P1]
    counts = angle / RAD_PER_COUNT
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)  # whole encoder steps
    assert np.all(np.isnan(f[:, S.ANGLE_TRUE]))
    assert np.all(np.diff(f[:, S.DEVICE_T]) > 0.0)  # never back in time
    np.testing.assert_allclose(
        np.diff(f[:, S.DEVICE_T]) / DEVICE_PERIOD_S, np.round(np.diff(f[:, S.DEVICE_T]) / DEVICE_PERIOD_S), atol=1e-6
    )
    assert np.all((f[:, [S.F1, S.F2]] > 0.0) & (f[:, [S.F1, S.F2]] < 2000.0))
    np.testing.assert_allclose(f[:, S.P1] + f[:, S.P2], 6.0, atol=0.1)  # co-contraction at p0 = 3

    rest, pos, neg = t < 0.2, (t > 1.2) & (t < 1.5), t > 2.7
    assert np.all(np.abs(angle[rest]) < 0.01) and np.all(np.abs(dp_meas[rest]) < 0.05)
    # Positive Δp: muscle 2 above muscle 1, and the joint turns positive (K_J ≈ 0.39 rad per kg/cm²).
    assert np.all(dp_meas[pos] > 0.8) and np.all(angle[pos] > 0.1)
    assert np.all(dp_meas[neg] < -0.8) and np.all(angle[neg] < -0.1)
    assert np.percentile(hw.round_trips_s(), 99) < 0.020


@pytest.mark.system
def test_device_holds_its_safe_state_when_commands_stop(emulator: EmulatorFactory) -> None:
    emu = emulator()
    hw = connect(emu, timeout_s=0.020)
    run_loop(hw, lambda t: 0.5, 0.3)
    assert hw.device_dp_kgcm2 == 0.5 and not hw.device_flags
    out = new_sensor_frame()
    deadline = time.perf_counter() + 0.2  # reads only: no command for longer than 50 ms
    while time.perf_counter() < deadline:
        time.sleep(0.001)
        status = hw.read(0.0, PERIOD_S, out)
    assert status == Status.ERROR and hw.last_fault == LinkFault.DEVICE_SAFE_STATE
    assert hw.device_flags == DeviceFlag.SAFE_STATE | DeviceFlag.CMD_TIMEOUT
    assert hw.device_dp_kgcm2 == 0.0
    trace = run_loop(hw, lambda t: 0.5, 0.05)  # commands again: the device follows them again
    assert Status.ERROR not in trace.status[-50:] and hw.device_dp_kgcm2 == 0.5
    assert hw.deactivate() == Status.OK
    # A second controller session takes over the same device at once.
    hw2 = connect(emu)
    trace = run_loop(hw2, lambda t: -0.25, 0.1)
    assert_rarely(trace.count(Status.ERROR), trace, "ERROR reads")
    assert hw2.device_dp_kgcm2 == -0.25
    assert hw2.deactivate() == Status.OK


@pytest.mark.system
def test_dropped_datagrams_are_counted_lost(emulator: EmulatorFactory) -> None:
    emu = emulator("--drop-rate", "0.1", "--seed", "3")
    hw = connect(emu, timeout_s=0.020)
    trace = run_loop(hw, step_plan, 1.5)
    stats = hw.stats()
    hw.deactivate()
    sent_by_device = stats.rx + stats.lost
    assert 0.3 * trace.status.size < sent_by_device < 1.1 * trace.status.size  # (a busy machine slows the device)
    assert 0.07 < stats.lost / sent_by_device < 0.13, stats
    assert (stats.duplicate, stats.out_of_order) == (0, 0)
    assert trace.count(Status.NO_DATA) >= stats.lost // 2  # a lost sample shows as a tick without data
    assert_rarely(trace.count(Status.ERROR), trace, "ERROR reads")


@pytest.mark.system
def test_duplicates_and_reordering_on_the_wire(emulator: EmulatorFactory) -> None:
    emu = emulator("--duplicate-rate", "0.05", "--reorder-rate", "0.05")
    hw = connect(emu, timeout_s=0.020)
    trace = run_loop(hw, step_plan, 1.0)
    stats = hw.stats()
    hw.deactivate()
    n = stats.rx - stats.duplicate  # datagrams the device produced (none lost)
    assert n > 0.3 * trace.status.size
    assert 0.02 * n < stats.duplicate < 0.08 * n, stats
    assert 0.02 * n < stats.out_of_order < 0.08 * n, stats
    assert stats.lost == 0  # every overtaken datagram turned up
    f = trace.frames[trace.ok()]
    assert np.all(np.diff(f[:, S.DEVICE_T]) > 0.0)  # the frame never went back in time


@pytest.mark.system
def test_a_slow_link_is_an_error_after_the_timeout(
    emulator: EmulatorFactory, capsys: pytest.CaptureFixture[str]
) -> None:
    emu = emulator("--delay-ms", "20")
    hw = connect(emu, timeout_s=0.005)  # the handshake waits the 20 ms out
    trace = run_loop(hw, step_plan, 0.5)
    stats = hw.stats()
    rtt = hw.round_trips_s()
    report_round_trips(capsys, "20 ms delay injected", rtt)
    hw.deactivate()
    err = trace.status == Status.ERROR
    # A read must fail when a command went out 7–18 ms before it: with 20 ms of delay it cannot
    # be acknowledged yet, and it is older than the 5 ms timeout (2 ms of slack either side).
    # (Reads after a stall of the test itself may pass: every command before it was answered.)
    t = trace.t_s
    must_fail = np.searchsorted(t, t - 0.007, side="left") > np.searchsorted(t, t - 0.018, side="right")
    assert must_fail.sum() > 0.5 * t.size
    assert np.all(err[must_fail])
    assert hw.last_fault == LinkFault.ACK_TIMEOUT
    assert stats.late > 0.9 * stats.rx
    assert 0.019 < np.median(rtt) < 0.040


@pytest.mark.system
def test_a_frozen_encoder_stops_the_angle_not_the_pressures(emulator: EmulatorFactory) -> None:
    emu = emulator("--freeze-encoder-at", "1")
    hw = connect(emu, timeout_s=0.020)
    # A 2 Hz sine: the joint and the pressures keep moving throughout.
    trace = run_loop(hw, lambda t: 0.5 * math.sin(4.0 * math.pi * t), 5.0, stop=device_time_reaches(1.4))
    assert hw.deactivate() == Status.OK
    f = trace.frames[trace.ok()]
    device_t, angle, dp_meas = f[:, S.DEVICE_T], f[:, S.ANGLE], f[:, S.P2] - f[:, S.P1]
    before = (device_t > 0.6) & (device_t < 1.0)
    after = device_t >= 1.0
    assert device_t[-1] >= 1.4 and after.sum() > 100
    assert np.ptp(angle[before]) > 0.02  # it was moving…
    assert np.ptp(angle[after]) == 0.0  # …and reads one value from the freeze on
    assert np.ptp(dp_meas[after]) > 0.3  # while the pressures go on following Δp
    # A frozen encoder is no link fault (the supervisor must notice it): the reads stay OK.
    assert_rarely(trace.count(Status.ERROR), trace, "ERROR reads")


@pytest.mark.system
def test_a_dead_device_is_an_error_within_the_timeout(emulator: EmulatorFactory) -> None:
    emu = emulator("--die-at", "1")
    timeout_s = 0.005
    hw = connect(emu, timeout_s=timeout_s)
    dead_for = [0]

    def stop(k: int, status: Status, out: Vec) -> bool:
        """A tenth of a second of errors after the last sample (device time ≥ 0.999 s)."""
        dead_for[0] = dead_for[0] + 1 if status == Status.ERROR and out[S.DEVICE_T] > 0.999 else 0
        return dead_for[0] >= 200

    trace = run_loop(hw, step_plan, 10.0, stop=stop)
    assert emu.proc.wait(5.0) == DIE_EXIT_CODE
    ok = np.nonzero(trace.ok())[0]
    last_ok = int(ok[-1])
    assert trace.frames[last_ok, S.DEVICE_T] == pytest.approx(1.0 - DEVICE_PERIOD_S)  # the last sample before death
    err = np.nonzero(trace.status == Status.ERROR)[0]
    err = err[err > last_ok]  # (a busy machine may show a transient error before the death, too)
    assert err.size > 0
    assert np.all(trace.status[err[0] :] == Status.ERROR)  # and it stays dead
    assert hw.last_fault == LinkFault.RX_TIMEOUT
    # The last datagram was drained by the last OK read; ERROR follows timeout_s later, at the
    # first read after that (one period), with slack for a shared machine.
    delay_s = trace.t_s[err[0]] - trace.t_s[last_ok]
    assert timeout_s - 1e-4 < delay_s < timeout_s + PERIOD_S + 0.010
    assert hw.deactivate() == Status.ERROR  # nobody confirms the safe state
