"""The testbed behind the hardware Protocol: Δp out and sensors in over UDP.

One COMMAND datagram per write(), a stream of SENSOR datagrams drained by read() (wire format
in drivers/testbed/protocol.py, behaviour in docs/testbed-protocol.md). The socket is
non-blocking and every buffer is preallocated, so a tick costs a send, a few receives and
the unpacking of what arrived; the real-time loop never waits on the network. That per-tick
work is compiled (drivers/testbed/link.py): read() and write() call it, and so does the
compiled real-time loop, without the interpreter (`compiled_link`).
"""

from __future__ import annotations

import logging
import math
import os
import secrets
import socket
import time
from dataclasses import dataclass
from types import TracebackType

import numpy as np
import numpy.typing as npt

from drivers.native import SO_TIMESTAMPNS
from drivers.protocol import FaultKind, SensorFrame, Status
from drivers.testbed import link as _link
from drivers.testbed.link import LK, LKF, Link, LinkFault
from drivers.testbed.protocol import DEFAULT_STEPS_PER_TURN, CommandFlag, DeviceFlag, wait_readable
from drivers.words import VectorWord

log = logging.getLogger(__name__)

_MIN_SEND_RING = 8192  # host send times kept per command seq: at least 4 s at 2 kHz
_MAX_WRITE_RATE_HZ = 20_000  # the ring also spans timeout_s at up to this write rate
_HANDSHAKE_RESEND_S = 0.010
_SAFE = int(CommandFlag.SAFE_STATE)
_DEVICE_SAFE = int(DeviceFlag.SAFE_STATE)
_U64 = 1 << 64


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
    last_errno: int  # errno of the last failed send or receive (0: none)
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
        ring = max(_MIN_SEND_RING, 1 << math.ceil(math.log2(timeout_s * _MAX_WRITE_RATE_HZ + 1)))
        self.link: Link = _link.new_link(ring, rtt_capacity, round(timeout_s * 1e9), 2.0 * math.pi / steps_per_turn)
        """The link's state, as the compiled code (this driver's and the real-time loop's) keeps it."""
        self.rtt_s: npt.NDArray[np.float64] = self.link.rtt_s
        """Recent round trips, s, as a ring (newest at (rtt_count - 1) % len); see round_trips_s()."""
        self._sock: socket.socket | None = None
        self._detail = ""  # why configure() or activate() failed, in words (fault_detail)
        self._reset_link()

    @property
    def active(self) -> bool:
        """Between activate() and deactivate() (or close())."""
        return bool(self.link.lk[LK.ACTIVE])

    @active.setter
    def active(self, on: bool) -> None:
        self.link.lk[LK.ACTIVE] = int(on)

    _sent_seq = VectorWord(LK.SENT_SEQ, "link.lk")
    _acked_seq = VectorWord(LK.ACKED_SEQ, "link.lk")
    _newest_flags = VectorWord(LK.NEWEST_FLAGS, "link.lk")

    @property
    def last_fault(self) -> LinkFault:
        """Why the last read() or write() returned ERROR (NONE: it did not)."""
        return LinkFault(int(self.link.lk[LK.LAST_FAULT]))

    @last_fault.setter
    def last_fault(self, fault: LinkFault) -> None:
        self.link.lk[LK.LAST_FAULT] = int(fault)

    # -- Protocol ---------------------------------------------------------------------------

    def configure(self) -> Status:
        """Open the socket and check the device answers: a safe-state command must be acknowledged."""
        self.close()
        self._detail = ""
        _link.warm_up()  # compiled (or loaded) now, not during the handshake's first timeout
        try:
            family, _, _, _, sockaddr = socket.getaddrinfo(self.addr[0], self.addr[1], type=socket.SOCK_DGRAM)[0]
            sock = socket.socket(family, socket.SOCK_DGRAM)
        except OSError as e:
            return self._refused(f"cannot open a socket to {self._where}: {e}")
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.rcvbuf_bytes)
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)  # the kernel's receive stamps
            if self.bind_addr is not None:
                sock.bind(self.bind_addr)
            sock.connect(sockaddr)  # the kernel then drops datagrams from any other peer
            sock.setblocking(False)
        except OSError as e:
            sock.close()
            return self._refused(f"cannot connect to {self._where}: {e}")
        self._sock = sock
        self._reset_link()
        session = secrets.randbits(64) or 1
        self.link.lk[LK.SESSION] = session - _U64 if session >= _U64 >> 1 else session  # the u64's bits
        self.link.lk[LK.FD] = sock.fileno()
        if not self._handshake(self.connect_timeout_s):
            self.close()
            return self._refused(self._no_answer())
        log.info("testbed %s: answering (session %016x)", self.addr, self.session)
        return Status.OK

    def activate(self) -> Status:
        """Start the exchange at Δp = 0: a fresh acknowledged handshake, then counters from zero."""
        self._detail = ""
        if self._sock is None:
            self.last_fault = LinkFault.INACTIVE
            return self._refused("activate() before configure()")
        self.poll()  # whatever queued up since configure()
        if not self._handshake(self.connect_timeout_s):
            return self._refused(self._no_answer())
        self._reset_counters()
        lk = self.link.lk
        lk[LK.FRESH] = 0
        lk[LK.LAST_RX_NS] = time.perf_counter_ns()
        lk[LK.ACTIVE] = 1
        return Status.OK

    def read(self, t_s: float, period_s: float, out: SensorFrame) -> Status:
        """Drain the socket; fill `out` from the newest sensor datagram if one arrived since the last read."""
        return Status(_link.link_read(self.link, out))

    def write(self, t_s: float, period_s: float, dp_cmd_kgcm2: float) -> Status:
        """Send the Δp command for the coming period, clipped to ±DP_LIMIT_KGCM2 whatever the caller
        computed (non-finite Δp: 0 with the safe-state flag, and ERROR)."""
        return Status(_link.link_write(self.link, float(dp_cmd_kgcm2)))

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

        read() does the same (compiled: drivers/testbed/link.py); a benchmark may call it
        between reads so that arrival times are resolved finer than the control period (the
        round trips use the kernel's receive stamps either way).
        """
        return int(_link.link_poll(self.link))

    @property
    def link_fault_kinds(self) -> tuple[FaultKind, ...]:
        """LINK_FAULT_KIND by code, for the compiled loop (which trips by a fault's code)."""
        return tuple(LINK_FAULT_KIND[f] for f in LinkFault)

    def compiled_link(self) -> Link | None:
        """The link's state for the compiled real-time loop, which then does read() and write()
        itself (drivers/testbed/link.py); None when read, write or poll is overridden (by a
        subclass or on the instance): the loop then calls them, so an override is never bypassed."""
        for name in ("read", "write", "poll"):
            if getattr(type(self), name) is not getattr(TestbedHardware, name) or name in vars(self):
                return None
        return self.link

    def stats(self) -> LinkStats:
        """A snapshot of the link's counters (allocates; not for every tick)."""
        lk = self.link.lk
        return LinkStats(
            tx=int(lk[LK.TX]),
            rx=int(lk[LK.RX]),
            lost=int(lk[LK.LOST]),
            out_of_order=int(lk[LK.OUT_OF_ORDER]),
            duplicate=int(lk[LK.DUPLICATE]),
            late=int(lk[LK.LATE]),
            malformed=int(lk[LK.MALFORMED]),
            foreign=int(lk[LK.FOREIGN]),
            link_errors=int(lk[LK.LINK_ERRORS]),
            ok_reads=int(lk[LK.OK_READS]),
            no_data_reads=int(lk[LK.NO_DATA_READS]),
            error_reads=int(lk[LK.ERROR_READS]),
            sent_seq=int(lk[LK.SENT_SEQ]),
            acked_seq=int(lk[LK.ACKED_SEQ]),
            device_flags=int(lk[LK.NEWEST_FLAGS]),
            last_fault=self.last_fault.name,
            last_errno=int(lk[LK.LAST_ERRNO]),
            rtt_count=int(lk[LK.RTT_COUNT]),
            rtt_last_s=float(self.link.lkf[LKF.RTT_LAST_S]),
        )

    @property
    def fault_detail(self) -> str:
        """The last failure in words: why configure() or activate() failed, else the link's last fault."""
        if self._detail:
            return self._detail
        return self.fault_text(int(self.last_fault))

    def fault_text(self, code: int) -> str:
        """The words for LinkFault `code` on this link (its address, timeout and last errno)."""
        if code not in LinkFault._value2member_map_:
            return f"link fault {code}"
        fault = LinkFault(code)
        timeout_ms = self.timeout_s * 1e3
        return {
            LinkFault.NONE: "no fault",
            LinkFault.INACTIVE: "the link is not active",
            LinkFault.RX_TIMEOUT: f"no sensor datagram from {self._where} for more than {timeout_ms:g} ms",
            LinkFault.ACK_TIMEOUT: f"a command to {self._where} unacknowledged for more than {timeout_ms:g} ms",
            LinkFault.DEVICE_SAFE_STATE: f"{self._where} went to its safe state by itself (no command for too long)",
            LinkFault.SEND_FAILED: f"sending to {self._where} failed ({os.strerror(int(self.link.lk[LK.LAST_ERRNO]))})",
            LinkFault.BAD_COMMAND: "a non-finite Δp command (Δp = 0 with the safe-state flag was sent)",
        }[fault]

    @property
    def fault_kind(self) -> FaultKind:
        """What the last ERROR was, for the loop: a link timeout or a driver error."""
        return LINK_FAULT_KIND[self.last_fault]

    def round_trips_s(self) -> npt.NDArray[np.float64]:
        """The recorded round trips, oldest first, s (a copy; at most rtt_capacity of them)."""
        n, cap = int(self.link.lk[LK.RTT_COUNT]), self.rtt_s.size
        if n <= cap:
            return self.rtt_s[:n].copy()
        k = n % cap
        return np.concatenate((self.rtt_s[k:], self.rtt_s[:k]))

    @property
    def device_dp_kgcm2(self) -> float:
        """The Δp the device reported applying in the newest sensor datagram (NaN before one)."""
        return float(_link.newest_dp_kgcm2(self.link))

    @property
    def device_flags(self) -> DeviceFlag:
        """The device's state bits in the newest sensor datagram."""
        return DeviceFlag(self._newest_flags)

    @property
    def session(self) -> int:
        """This configure()'s session id (what the device echoes; 0 before configure)."""
        return int(self.link.lk[LK.SESSION]) % _U64

    def close(self) -> None:
        """Close the socket without the safe-state sequence (deactivate() does that first)."""
        self.active = False
        self.link.lk[LK.FD] = -1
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

    @property
    def _where(self) -> str:
        return f"{self.addr[0]}:{self.addr[1]}"

    def _no_answer(self) -> str:
        return (f"no testbed answers at {self._where} (no sensor datagram acknowledged a safe-state command "
                f"within {self.connect_timeout_s:g} s): is the device on, and listening on that port?")  # fmt: skip

    def _refused(self, detail: str) -> Status:
        """configure() or activate() refused: ERROR, with the reason kept (fault_detail: the loop's one
        line says it; logged here only at INFO, so a command line does not say it twice)."""
        self._detail = detail
        log.info("testbed: %s", detail)
        return Status.ERROR

    def _send(self, dp_kgcm2: float, flags: int) -> Status:
        return Status(_link.link_send(self.link, dp_kgcm2, flags))

    def _record_rtt(self, rtt_s: float) -> None:
        _link.record_rtt(self.link, rtt_s)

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
        """Until the socket has a datagram or timeout_s passed."""
        if self._sock is not None:
            wait_readable(self._sock, timeout_s)

    def _reset_link(self) -> None:
        """Per-session state: sequence numbers, the newest datagram, and every counter."""
        lk = self.link.lk
        lk[LK.SENT_SEQ] = 0
        lk[LK.ACKED_SEQ] = 0
        lk[LK.NEWEST_SEQ] = -1
        lk[LK.NEWEST_FLAGS] = 0
        lk[LK.FRESH] = 0
        lk[LK.LAST_RX_NS] = 0
        self.link.seen_seq.fill(-1)
        self._reset_counters()

    def _reset_counters(self) -> None:
        lk = self.link.lk
        for word in _link.COUNTERS:
            lk[word] = 0
        lk[LK.RTT_COUNT] = 0
        self.link.lkf[LKF.RTT_LAST_S] = math.nan
        self.rtt_s.fill(np.nan)
        self.last_fault = LinkFault.NONE
