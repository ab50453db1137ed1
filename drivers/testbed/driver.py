"""The testbed behind the hardware Protocol: Δp out and sensors in over UDP.

One COMMAND datagram per write(), a stream of SENSOR datagrams drained by read() (wire format
in drivers/testbed/protocol.py, behaviour in docs/testbed-protocol.md). The socket is
non-blocking and every buffer is preallocated, so a tick costs a send, a few receives and
the unpacking of what arrived; the real-time loop never waits on the network.
"""

from __future__ import annotations

import enum
import logging
import math
import secrets
import select
import socket
import struct
import time
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt

from drivers.params import DP_LIMIT_KGCM2
from drivers.protocol import FaultKind, S, SensorFrame, Status
from drivers.testbed.protocol import (
    COMMAND_SIZE,
    DEFAULT_STEPS_PER_TURN,
    MAGIC_SENSOR,
    SENSOR,
    SENSOR_SIZE,
    SN_ACK,
    SN_DEVICE_T,
    SN_DP_APPLIED,
    SN_ENCODER,
    SN_F1,
    SN_F2,
    SN_FLAGS,
    SN_MAGIC,
    SN_P1,
    SN_P2,
    SN_SEQ,
    SN_SESSION,
    SN_VERSION,
    VERSION,
    CommandFlag,
    DeviceFlag,
    pack_command_into,
)

log = logging.getLogger(__name__)

_MIN_SEND_RING = 8192  # host send times kept per command seq: at least 4 s at 2 kHz
_MAX_WRITE_RATE_HZ = 20_000  # the ring also spans timeout_s at up to this write rate
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux; the kernel's receive time stamp
_ANC_BYTES = socket.CMSG_SPACE(16)  # one struct timespec


def _kernel_stamp_ns(anc: list[tuple[int, int, bytes]]) -> int:
    """The SCM_TIMESTAMPNS of a received datagram (CLOCK_REALTIME ns), or 0 without one."""
    for level, kind, data in anc:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= 16:
            sec, nsec = struct.unpack_from("=qq", data)
            return sec * 1_000_000_000 + nsec
    return 0


_ORDER_WINDOW = 4096  # sensor seqs remembered for duplicate / out-of-order detection; a power of two
_RX_BUFFER_BYTES = 2048  # larger than any valid datagram, so an oversized one shows as malformed
_HANDSHAKE_RESEND_S = 0.010
_SAFE = int(CommandFlag.SAFE_STATE)
_DEVICE_SAFE = int(DeviceFlag.SAFE_STATE)
_DEVICE_CMD_TIMEOUT = int(DeviceFlag.CMD_TIMEOUT)
# The frame entries read() fills every tick, as plain ints (an IntEnum lookup costs as much as the store).
_FRAME_SLOTS = tuple(int(s) for s in (S.ANGLE, S.P1, S.P2, S.F1, S.F2, S.DEVICE_T, S.ANGLE_TRUE))


class LinkFault(enum.IntEnum):
    """Why the last read() or write() returned Status.ERROR (NONE: it did not)."""

    NONE = 0
    INACTIVE = 1  # not configured / not active
    RX_TIMEOUT = 2  # no sensor datagram for longer than timeout_s
    ACK_TIMEOUT = 3  # a command sent more than timeout_s ago is still unacknowledged
    DEVICE_SAFE_STATE = 4  # the device reports it fell back to its own safe state (command timeout)
    SEND_FAILED = 5  # the socket refused the command (device port closed, buffer full, ...)
    BAD_COMMAND = 6  # write() got a non-finite Δp; Δp = 0 with the safe-state flag was sent instead


LINK_FAULT_KIND: dict[LinkFault, FaultKind] = {
    LinkFault.NONE: FaultKind.NONE,
    LinkFault.INACTIVE: FaultKind.DEVICE,
    LinkFault.RX_TIMEOUT: FaultKind.LINK_TIMEOUT,
    LinkFault.ACK_TIMEOUT: FaultKind.LINK_TIMEOUT,
    LinkFault.DEVICE_SAFE_STATE: FaultKind.DEVICE,  # the device's own timeout: it reports, the link works
    LinkFault.SEND_FAILED: FaultKind.DEVICE,
    LinkFault.BAD_COMMAND: FaultKind.DEVICE,
}
"""How the loop should read each link fault (a sensor timeout or a driver error)."""


@dataclass(frozen=True)
class LinkStats:
    """Counters of the link since activate() (since configure() before that).

    Sensor datagram bookkeeping is by the device's sequence number: `lost` are numbers never
    received (gaps, less those that turned up later), `out_of_order` arrived after a newer one
    (and were not used), `duplicate` were received twice, `late` arrived while a command sent
    more than timeout_s before was still unacknowledged (the round trip exceeded the timeout).
    """

    tx: int  # COMMAND datagrams sent
    rx: int  # valid SENSOR datagrams of this session received
    lost: int
    out_of_order: int
    duplicate: int
    late: int
    malformed: int  # wrong size, magic or version
    foreign: int  # valid datagrams of another session
    link_errors: int  # socket errors on send or receive (e.g. ICMP port unreachable)
    ok_reads: int
    no_data_reads: int
    error_reads: int
    sent_seq: int  # the last command sequence number sent
    acked_seq: int  # the newest command sequence number the device has acknowledged
    device_flags: int  # DeviceFlag bits of the newest sensor datagram
    last_fault: str  # LinkFault name of the last ERROR
    rtt_count: int  # round-trip samples recorded (the array keeps the newest ones)
    rtt_last_s: float  # the last round trip, s (NaN before the first)


class TestbedHardware:
    """The ISAC Soft Arm testbed over UDP: one COMMAND per write, SENSOR datagrams per read.

    read() drains every pending datagram and uses the newest; it returns NO_DATA when nothing
    new came this period and ERROR when nothing came for longer than `timeout_s`, when a
    command has gone unacknowledged for that long (the link is too slow to control through),
    or when the device reports its own command-timeout safe state. On NO_DATA and ERROR the
    frame is left as it was. t_s and period_s are not used: timeouts run on the host's
    monotonic clock, because they are about the link, not the plan.

    Args:
        addr: the device's (host, port).
        timeout_s: how long without data, or without an acknowledgement, is a link fault.
        steps_per_turn: encoder counts per turn (the testbed's encoder: 8000).
        connect_timeout_s: how long configure() and activate() wait for the device to answer.
        bind_addr: a local (host, port) to send from; None: any.
        rtt_capacity: round-trip samples kept in `rtt_s`.
        rcvbuf_bytes: the socket's receive buffer (room for a stall of the loop).
        safe_repeats: safe-state commands deactivate() sends at once.
    """

    __test__ = False  # not a pytest test class, despite the name

    name = "testbed"
    simulated = False

    def __init__(
        self,
        addr: tuple[str, int],
        timeout_s: float = 0.005,
        *,
        steps_per_turn: int = DEFAULT_STEPS_PER_TURN,
        connect_timeout_s: float = 1.0,
        bind_addr: tuple[str, int] | None = None,
        rtt_capacity: int = 65536,
        rcvbuf_bytes: int = 1 << 20,
        safe_repeats: int = 3,
    ) -> None:
        if not timeout_s > 0.0:
            raise ValueError(f"timeout_s: must be positive (got {timeout_s})")
        if steps_per_turn <= 0:
            raise ValueError(f"steps_per_turn: must be positive (got {steps_per_turn})")
        if rtt_capacity <= 0:
            raise ValueError(f"rtt_capacity: must be positive (got {rtt_capacity})")
        self.addr = addr
        self.timeout_s = timeout_s
        self.steps_per_turn = steps_per_turn
        self.connect_timeout_s = connect_timeout_s
        self.bind_addr = bind_addr
        self.rcvbuf_bytes = rcvbuf_bytes
        self.safe_repeats = max(1, safe_repeats)
        self.active = False
        self.last_fault = LinkFault.NONE
        self.rtt_s: npt.NDArray[np.float64] = np.full(rtt_capacity, np.nan)
        """Recent round trips, s, as a ring (newest at (rtt_count - 1) % len); see round_trips_s()."""
        self._timeout_ns = round(timeout_s * 1e9)
        self._rad_per_count = 2.0 * math.pi / steps_per_turn
        self._sock: socket.socket | None = None
        self._tx_buf = bytearray(COMMAND_SIZE)
        self._rx_buf = bytearray(_RX_BUFFER_BYTES)
        self._rx_bufs = [memoryview(self._rx_buf)]
        ring = max(_MIN_SEND_RING, 1 << math.ceil(math.log2(timeout_s * _MAX_WRITE_RATE_HZ + 1)))
        self._send_ring = ring  # a power of two, so a seq's slot is seq & (ring - 1)
        self._send_mask = ring - 1
        self._send_t_ns = [0] * ring
        self._send_wall_ns = [0] * ring  # CLOCK_REALTIME, to compare with the kernel's receive stamps
        self._seen_seq = [-1] * _ORDER_WINDOW
        self._session = 0
        # Per-session state and counters (values set by _reset_link).
        self._sent_seq: int = 0
        self._acked_seq: int = 0
        self._newest_seq: int = -1
        self._newest: tuple[Any, ...] = ()
        self._newest_flags: int = 0
        self._fresh: bool = False
        self._last_rx_ns: int = 0
        self._reset_link()

    # -- Protocol ---------------------------------------------------------------------------

    def configure(self) -> Status:
        """Open the socket and check the device answers: a safe-state command must be acknowledged."""
        self.close()
        try:
            family, _, _, _, sockaddr = socket.getaddrinfo(self.addr[0], self.addr[1], type=socket.SOCK_DGRAM)[0]
            sock = socket.socket(family, socket.SOCK_DGRAM)
        except OSError as e:
            log.error("testbed %s: cannot open a socket: %s", self.addr, e)
            return Status.ERROR
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.rcvbuf_bytes)
            sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            if self.bind_addr is not None:
                sock.bind(self.bind_addr)
            sock.connect(sockaddr)  # the kernel then drops datagrams from any other peer
            sock.setblocking(False)
        except OSError as e:
            sock.close()
            log.error("testbed %s: cannot connect: %s", self.addr, e)
            return Status.ERROR
        self._sock = sock
        self._session = secrets.randbits(64) or 1
        self._reset_link()
        if not self._handshake(self.connect_timeout_s):
            log.error("testbed %s: no answer within %.3f s", self.addr, self.connect_timeout_s)
            self.close()
            return Status.ERROR
        log.info("testbed %s: answering (session %016x)", self.addr, self._session)
        return Status.OK

    def activate(self) -> Status:
        """Start the exchange at Δp = 0: a fresh acknowledged handshake, then counters from zero."""
        if self._sock is None:
            self.last_fault = LinkFault.INACTIVE
            return Status.ERROR
        self.poll()  # whatever queued up since configure()
        if not self._handshake(self.connect_timeout_s):
            log.error("testbed %s: no answer on activate", self.addr)
            return Status.ERROR
        self._reset_counters()
        self._fresh = False
        self._last_rx_ns = time.perf_counter_ns()
        self.active = True
        return Status.OK

    def read(self, t_s: float, period_s: float, out: SensorFrame) -> Status:
        """Drain the socket; fill `out` from the newest sensor datagram if one arrived since the last read."""
        if not self.active:
            self.last_fault = LinkFault.INACTIVE
            return Status.ERROR
        self.poll()
        now_ns = time.perf_counter_ns()
        fault = LinkFault.NONE
        if now_ns - self._last_rx_ns > self._timeout_ns:
            fault = LinkFault.RX_TIMEOUT
        elif self._ack_overdue(now_ns):
            fault = LinkFault.ACK_TIMEOUT
        elif self._newest_flags & _DEVICE_CMD_TIMEOUT:
            fault = LinkFault.DEVICE_SAFE_STATE
        if fault != LinkFault.NONE:
            self._fresh = False
            self.last_fault = fault
            self._error_reads += 1
            return Status.ERROR
        if not self._fresh:
            self._no_data_reads += 1
            return Status.NO_DATA
        t = self._newest
        angle, p1, p2, f1, f2, device_t, angle_true = _FRAME_SLOTS
        out[angle] = t[SN_ENCODER] * self._rad_per_count
        out[p1] = t[SN_P1]
        out[p2] = t[SN_P2]
        out[f1] = t[SN_F1]
        out[f2] = t[SN_F2]
        out[device_t] = t[SN_DEVICE_T] * 1e-9
        out[angle_true] = math.nan  # the real joint has no ground truth
        self._fresh = False
        self._ok_reads += 1
        return Status.OK

    def write(self, t_s: float, period_s: float, dp_cmd_kgcm2: float) -> Status:
        """Send the Δp command for the coming period, clipped to ±DP_LIMIT_KGCM2 whatever the caller
        computed (non-finite Δp: 0 with the safe-state flag, and ERROR)."""
        if not self.active:
            self.last_fault = LinkFault.INACTIVE
            return Status.ERROR
        if math.isfinite(dp_cmd_kgcm2):
            return self._send(min(max(dp_cmd_kgcm2, -DP_LIMIT_KGCM2), DP_LIMIT_KGCM2), 0)
        self._send(0.0, _SAFE)
        self.last_fault = LinkFault.BAD_COMMAND
        return Status.ERROR

    def deactivate(self) -> Status:
        """Request the safe state (Δp = 0, flag set) a few times, wait for it to be confirmed, close.

        ERROR if the device did not confirm; it then falls back to its own safe state once
        commands stop (docs/testbed-protocol.md), but the caller should know.
        """
        if self._sock is None:
            self.active = False
            return Status.OK
        first = self._sent_seq + 1
        for _ in range(self.safe_repeats - 1):
            self._send(0.0, _SAFE)
        # ...and then as a handshake, resent until one of them is acknowledged: that ack comes
        # on a datagram the device sent while holding Δp = 0.
        timeout_s = max(10.0 * self.timeout_s, 0.05)
        confirmed = self._handshake(timeout_s, first) and bool(self._newest_flags & _DEVICE_SAFE)
        self.close()
        if not confirmed:
            log.warning("testbed %s: the safe state was not confirmed", self.addr)
            return Status.ERROR
        return Status.OK

    # -- beyond the Protocol ----------------------------------------------------------------

    def poll(self) -> int:
        """Receive every pending sensor datagram (no waiting); the number of new newest ones.

        read() calls it; a benchmark may also call it between ticks so that arrival times
        (and so the round trips) are resolved finer than the control period.
        """
        sock = self._sock
        if sock is None:
            return 0
        buf = self._rx_buf
        n_new = 0
        bufs = self._rx_bufs
        while True:
            try:
                # The kernel stamps each datagram on arrival (SO_TIMESTAMPNS): round trips are
                # then exact even though the loop only reads once per control period.
                nbytes, anc, _, _ = sock.recvmsg_into(bufs, _ANC_BYTES)
            except BlockingIOError:
                break
            except ConnectionRefusedError:  # an ICMP error from an earlier send, reported once
                self._link_errors += 1
                continue
            except OSError as e:
                self._link_errors += 1
                log.debug("testbed %s: receive failed: %s", self.addr, e)
                break
            now_ns = time.perf_counter_ns()
            rx_wall_ns = _kernel_stamp_ns(anc)
            if nbytes != SENSOR_SIZE:
                self._malformed += 1
                continue
            t = SENSOR.unpack_from(buf)
            if t[SN_MAGIC] != MAGIC_SENSOR or t[SN_VERSION] != VERSION:
                self._malformed += 1
                continue
            if t[SN_SESSION] != self._session:
                self._foreign += 1
                continue
            self._rx += 1
            self._last_rx_ns = now_ns
            if not self._accept_seq(t[SN_SEQ]):
                continue
            n_new += 1
            self._newest = t
            self._newest_flags = t[SN_FLAGS]
            self._fresh = True
            ack = t[SN_ACK]
            if self._acked_seq < ack <= self._sent_seq:
                if self._sent_seq - ack < self._send_ring:
                    if rx_wall_ns:
                        self._record_rtt((rx_wall_ns - self._send_wall_ns[ack & self._send_mask]) * 1e-9)
                    else:
                        self._record_rtt((now_ns - self._send_t_ns[ack & self._send_mask]) * 1e-9)
                self._acked_seq = ack
            if self._ack_overdue(now_ns):
                self._late += 1
        return n_new

    def stats(self) -> LinkStats:
        """A snapshot of the link's counters (allocates; not for every tick)."""
        return LinkStats(
            tx=self._tx,
            rx=self._rx,
            lost=self._lost,
            out_of_order=self._out_of_order,
            duplicate=self._duplicate,
            late=self._late,
            malformed=self._malformed,
            foreign=self._foreign,
            link_errors=self._link_errors,
            ok_reads=self._ok_reads,
            no_data_reads=self._no_data_reads,
            error_reads=self._error_reads,
            sent_seq=self._sent_seq,
            acked_seq=self._acked_seq,
            device_flags=self._newest_flags,
            last_fault=self.last_fault.name,
            rtt_count=self._rtt_count,
            rtt_last_s=self._rtt_last_s,
        )

    @property
    def fault_kind(self) -> FaultKind:
        """What the last ERROR was, for the loop: a link timeout or a driver error."""
        return LINK_FAULT_KIND[self.last_fault]

    def round_trips_s(self) -> npt.NDArray[np.float64]:
        """The recorded round trips, oldest first, s (a copy; at most rtt_capacity of them)."""
        n, cap = self._rtt_count, self.rtt_s.size
        if n <= cap:
            return self.rtt_s[:n].copy()
        k = n % cap
        return np.concatenate((self.rtt_s[k:], self.rtt_s[:k]))

    @property
    def device_dp_kgcm2(self) -> float:
        """The Δp the device reported applying in the newest sensor datagram (NaN before one)."""
        return float(self._newest[SN_DP_APPLIED]) if self._newest else math.nan

    @property
    def device_flags(self) -> DeviceFlag:
        """The device's state bits in the newest sensor datagram."""
        return DeviceFlag(self._newest_flags)

    @property
    def session(self) -> int:
        """This configure()'s session id (what the device echoes; 0 before configure)."""
        return self._session

    def close(self) -> None:
        """Close the socket without the safe-state sequence (deactivate() does that first)."""
        self.active = False
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> TestbedHardware:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self.active:
            self.deactivate()
        self.close()

    # -- internals --------------------------------------------------------------------------

    def _send(self, dp_kgcm2: float, flags: int) -> Status:
        sock = self._sock
        if sock is None:
            self.last_fault = LinkFault.INACTIVE
            return Status.ERROR
        seq = self._sent_seq + 1
        now_ns = time.perf_counter_ns()
        pack_command_into(self._tx_buf, self._session, seq, dp_kgcm2, flags, now_ns)
        self._send_t_ns[seq & self._send_mask] = now_ns
        self._send_wall_ns[seq & self._send_mask] = time.time_ns()
        self._sent_seq = seq  # a command that failed to go out is still owed an acknowledgement
        try:
            sock.send(self._tx_buf)
        except OSError as e:
            self._link_errors += 1
            self.last_fault = LinkFault.SEND_FAILED
            log.debug("testbed %s: send failed: %s", self.addr, e)
            return Status.ERROR
        self._tx += 1
        return Status.OK

    def _accept_seq(self, seq: int) -> bool:
        """Sequence bookkeeping of one sensor datagram; True if it is the newest so far."""
        newest = self._newest_seq
        slot = seq & (_ORDER_WINDOW - 1)
        if newest < 0 or seq > newest:
            if newest >= 0:
                self._lost += seq - newest - 1
            self._newest_seq = seq
            self._seen_seq[slot] = seq
            return True
        if seq == newest or self._seen_seq[slot] == seq:
            self._duplicate += 1
        elif newest - seq < _ORDER_WINDOW:
            self._seen_seq[slot] = seq
            self._out_of_order += 1
            self._lost -= 1  # counted lost when the gap opened; it was only late
        else:
            self._out_of_order += 1  # older than the window: cannot tell, and too old to matter
        return False

    def _ack_overdue(self, now_ns: int) -> bool:
        """Whether the oldest unacknowledged command was sent more than timeout_s ago."""
        pending = self._sent_seq - self._acked_seq
        if pending <= 0:
            return False
        if pending >= self._send_ring:  # its send time was overwritten: older than the ring spans
            return True
        return now_ns - self._send_t_ns[(self._acked_seq + 1) & self._send_mask] > self._timeout_ns

    def _record_rtt(self, rtt_s: float) -> None:
        self.rtt_s[self._rtt_count % self.rtt_s.size] = rtt_s
        self._rtt_count += 1
        self._rtt_last_s = rtt_s

    def _handshake(self, timeout_s: float, first: int | None = None) -> bool:
        """Send safe-state commands until the device acknowledges one (blocking; not for the loop).

        Acknowledged means an ack_seq ≥ `first` (default: the first command this sends).
        """
        if first is None:
            first = self._sent_seq + 1
        deadline_ns = time.perf_counter_ns() + round(timeout_s * 1e9)
        next_send_ns = 0
        while True:
            now_ns = time.perf_counter_ns()
            if now_ns >= deadline_ns:
                return False
            if now_ns >= next_send_ns:
                self._send(0.0, _SAFE)
                next_send_ns = now_ns + round(_HANDSHAKE_RESEND_S * 1e9)
            self._wait_readable(min(_HANDSHAKE_RESEND_S, (deadline_ns - now_ns) * 1e-9))
            self.poll()
            if self._acked_seq >= first:
                # The resends are the same idempotent request: one acknowledged answers them all,
                # so none is left pending to trip the ack timeout of the first ticks.
                self._acked_seq = self._sent_seq
                return True

    def _wait_readable(self, timeout_s: float) -> None:
        if self._sock is not None:
            select.select([self._sock], [], [], max(timeout_s, 0.0))

    def _reset_link(self) -> None:
        """Per-session state: sequence numbers, the newest datagram, and every counter."""
        self._sent_seq = 0
        self._acked_seq = 0
        self._newest_seq = -1
        self._newest = ()
        self._newest_flags = 0
        self._fresh = False
        self._last_rx_ns = 0
        for i in range(_ORDER_WINDOW):
            self._seen_seq[i] = -1
        self._reset_counters()

    def _reset_counters(self) -> None:
        self._tx = 0
        self._rx = 0
        self._lost = 0
        self._out_of_order = 0
        self._duplicate = 0
        self._late = 0
        self._malformed = 0
        self._foreign = 0
        self._link_errors = 0
        self._ok_reads = 0
        self._no_data_reads = 0
        self._error_reads = 0
        self._rtt_count = 0
        self._rtt_last_s = math.nan
        self.rtt_s.fill(np.nan)
        self.last_fault = LinkFault.NONE
