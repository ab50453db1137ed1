"""The testbed link's per-tick work in compiled code: send a COMMAND, drain the SENSORs, keep
the sequence, acknowledgement and round-trip books, fill the sensor frame.

One implementation: `TestbedHardware.read`/`write`/`poll` call these functions, and the compiled
real-time loop (app.rt.fastloop.run_link) calls them itself, with no interpreter per tick. The
link's state is a `Link`: an int64 vector of words (LK: the socket's fd, the session, sequence
numbers, counters), a float64 one (LKF) and preallocated arrays; nothing is allocated per call.
Wire layouts come from drivers.testbed.protocol (the struct formats' own offsets).
"""

from __future__ import annotations

import enum
import math
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from drivers.jit import jit
from drivers.native import (
    EAGAIN,
    ECONNREFUSED,
    EINTR,
    kernel_stamp_ns,
    monotonic_ns,
    realtime_ns,
    recvmsg_into,
    send_bytes,
)
from drivers.params import DP_LIMIT_KGCM2
from drivers.protocol import S, Status
from drivers.testbed.protocol import (
    CM_DP,
    CM_FLAGS,
    CM_HOST_T,
    CM_SEQ,
    CM_SESSION,
    CM_VERSION,
    COMMAND_AT,
    COMMAND_SIZE,
    MAGIC_COMMAND_U32,
    MAGIC_SENSOR_U32,
    SENSOR_AT,
    SENSOR_SIZE,
    SN_ACK,
    SN_DEVICE_T,
    SN_DP_APPLIED,
    SN_ENCODER,
    SN_F1,
    SN_F2,
    SN_FLAGS,
    SN_P1,
    SN_P2,
    SN_SEQ,
    SN_SESSION,
    SN_VERSION,
    VERSION,
    CommandFlag,
    DeviceFlag,
)

ORDER_WINDOW = 4096  # sensor seqs remembered for duplicate / out-of-order detection; a power of two
RX_BUFFER_BYTES = 2048  # larger than any valid datagram, so an oversized one shows as malformed
CONTROL_BYTES = 64  # room for one SCM_TIMESTAMPNS (CMSG_SPACE(16) = 32)


class LinkFault(enum.IntEnum):
    """Why the last read() or write() returned Status.ERROR (NONE: it did not)."""

    NONE = 0
    INACTIVE = 1  # not configured / not active
    RX_TIMEOUT = 2  # no sensor datagram for longer than timeout_s
    ACK_TIMEOUT = 3  # a command sent more than timeout_s ago is still unacknowledged
    DEVICE_SAFE_STATE = 4  # the device reports it fell back to its own safe state (command timeout)
    SEND_FAILED = 5  # the socket refused the command (device port closed, buffer full, ...)
    BAD_COMMAND = 6  # write() got a non-finite Δp; Δp = 0 with the safe-state flag was sent instead


@enum.unique
class LK(enum.IntEnum):
    """The link's int64 words."""

    FD = 0  # the connected, non-blocking UDP socket (−1: none)
    SESSION = 1  # this configure()'s session id, as the 64 bits of the wire's u64
    ACTIVE = 2  # 1 between activate() and deactivate()
    TIMEOUT_NS = 3  # no data, or no acknowledgement, for longer than this is a link fault
    SENT_SEQ = 4  # the last command sequence number sent
    ACKED_SEQ = 5  # the newest command sequence number the device has acknowledged
    NEWEST_SEQ = 6  # the newest sensor datagram's seq (−1: none this session)
    NEWEST_FLAGS = 7  # its DeviceFlag bits
    FRESH = 8  # 1: a newer datagram arrived since the last read
    LAST_RX_NS = 9  # when a valid datagram of this session last arrived, CLOCK_MONOTONIC ns
    LAST_FAULT = 10  # LinkFault of the last ERROR
    RTT_COUNT = 11  # round trips recorded (the ring keeps the newest)
    TX = 12  # COMMAND datagrams sent
    RX = 13  # valid SENSOR datagrams of this session received
    LOST = 14
    OUT_OF_ORDER = 15
    DUPLICATE = 16
    LATE = 17
    MALFORMED = 18
    FOREIGN = 19
    LINK_ERRORS = 20
    OK_READS = 21
    NO_DATA_READS = 22
    ERROR_READS = 23
    LAST_ERRNO = 24  # errno of the last failed send or receive (0: none)


@enum.unique
class LKF(enum.IntEnum):
    """The link's float64 words."""

    RAD_PER_COUNT = 0  # the encoder's angle per count
    RTT_LAST_S = 1  # the last round trip (NaN before the first)


COUNTERS = tuple(LK)[LK.TX :]
"""The words activate() starts from zero (with the round trips and the last fault)."""


class Link(NamedTuple):
    """The link's state: what the compiled functions take (a tuple of arrays numba types once)."""

    lk: npt.NDArray[np.int64]
    lkf: npt.NDArray[np.float64]
    send_t_ns: npt.NDArray[np.int64]  # host send time per command seq (a ring: seq & (len − 1))
    send_wall_ns: npt.NDArray[np.int64]  # the same on CLOCK_REALTIME, beside the kernel's receive stamps
    seen_seq: npt.NDArray[np.int64]  # the sensor seqs of the order window (−1: none)
    rtt_s: npt.NDArray[np.float64]  # recent round trips, s (a ring: newest at (RTT_COUNT − 1) % len)
    rx: npt.NDArray[np.uint8]  # the receive buffer
    control: npt.NDArray[np.uint8]  # the receive's ancillary data
    newest: npt.NDArray[np.uint8]  # the newest accepted SENSOR datagram
    tx: npt.NDArray[np.uint8]  # the COMMAND being sent


def new_link(send_ring: int, rtt_capacity: int, timeout_ns: int, rad_per_count: float) -> Link:
    """A link with no socket (FD −1); send_ring must be a power of two."""
    assert send_ring > 0 and send_ring & (send_ring - 1) == 0
    lk = np.zeros(len(LK), dtype=np.int64)
    lk[LK.FD] = -1
    lk[LK.TIMEOUT_NS] = timeout_ns
    lk[LK.NEWEST_SEQ] = -1
    lkf = np.array([rad_per_count, math.nan])
    tx = np.zeros(COMMAND_SIZE, dtype=np.uint8)
    tx[:4].view(np.uint32)[0] = MAGIC_COMMAND_U32
    tx[COMMAND_AT[CM_VERSION]] = VERSION
    return Link(
        lk,
        lkf,
        np.zeros(send_ring, dtype=np.int64),
        np.zeros(send_ring, dtype=np.int64),
        np.full(ORDER_WINDOW, -1, dtype=np.int64),
        np.full(rtt_capacity, np.nan),
        np.zeros(RX_BUFFER_BYTES, dtype=np.uint8),
        np.zeros(CONTROL_BYTES, dtype=np.uint8),
        np.zeros(SENSOR_SIZE, dtype=np.uint8),
        tx,
    )


# Plain ints for compiled code, and the byte offsets of each field as a word index of its size.
_OK, _NO_DATA, _ERROR = int(Status.OK), int(Status.NO_DATA), int(Status.ERROR)
_SAFE = int(CommandFlag.SAFE_STATE)
_DEVICE_CMD_TIMEOUT = int(DeviceFlag.CMD_TIMEOUT)
_F_INACTIVE, _F_RX_TIMEOUT, _F_ACK_TIMEOUT = (int(f) for f in (LinkFault.INACTIVE, LinkFault.RX_TIMEOUT,
                                                                    LinkFault.ACK_TIMEOUT))  # fmt: skip
_F_DEVICE_SAFE, _F_SEND, _F_BAD = (int(f) for f in (LinkFault.DEVICE_SAFE_STATE, LinkFault.SEND_FAILED,
                                                     LinkFault.BAD_COMMAND))  # fmt: skip
_ANGLE, _P1, _P2, _F1, _F2, _DEVICE_T, _ANGLE_TRUE = (int(s) for s in (S.ANGLE, S.P1, S.P2, S.F1, S.F2, S.DEVICE_T,
                                                                        S.ANGLE_TRUE))  # fmt: skip
_CM_FLAGS = COMMAND_AT[CM_FLAGS]
_CM_SESSION, _CM_SEQ, _CM_DP, _CM_HOST_T = (COMMAND_AT[i] // 8 for i in (CM_SESSION, CM_SEQ, CM_DP, CM_HOST_T))
_SN_VERSION, _SN_FLAGS = SENSOR_AT[SN_VERSION], SENSOR_AT[SN_FLAGS]
_SN_SESSION, _SN_SEQ, _SN_ACK, _SN_DEVICE_T = (SENSOR_AT[i] // 8 for i in (SN_SESSION, SN_SEQ, SN_ACK, SN_DEVICE_T))
_SN_P1, _SN_P2, _SN_F1, _SN_F2, _SN_DP = (SENSOR_AT[i] // 8 for i in (SN_P1, SN_P2, SN_F1, SN_F2, SN_DP_APPLIED))
_SN_ENCODER = SENSOR_AT[SN_ENCODER] // 4
assert all(COMMAND_AT[i] % 8 == 0 for i in (CM_SESSION, CM_SEQ, CM_DP, CM_HOST_T))
assert all(SENSOR_AT[i] % 8 == 0 for i in (SN_SESSION, SN_SEQ, SN_ACK, SN_DEVICE_T, SN_P1, SN_P2, SN_F1, SN_F2,
                                           SN_DP_APPLIED))  # fmt: skip
assert [int(f) for f in LinkFault] == list(range(len(LinkFault)))  # the loop indexes its trips by code
assert SENSOR_AT[SN_ENCODER] % 4 == 0


@jit
def link_send(link: Link, dp_kgcm2: float, flags: int) -> int:
    """Send one COMMAND (the next seq, stamped with the host's clocks); a Status."""
    lk = link.lk
    if lk[LK.FD] < 0:
        lk[LK.LAST_FAULT] = _F_INACTIVE
        return _ERROR
    seq = lk[LK.SENT_SEQ] + 1
    now = monotonic_ns()
    tx = link.tx
    words = tx.view(np.int64)
    tx[_CM_FLAGS] = flags
    words[_CM_SESSION] = lk[LK.SESSION]
    words[_CM_SEQ] = seq
    tx.view(np.float64)[_CM_DP] = dp_kgcm2
    words[_CM_HOST_T] = now
    slot = seq & (link.send_t_ns.shape[0] - 1)
    link.send_t_ns[slot] = now
    link.send_wall_ns[slot] = realtime_ns()
    lk[LK.SENT_SEQ] = seq  # a command that failed to go out is still owed an acknowledgement
    n = send_bytes(lk[LK.FD], tx)
    while n == -EINTR:  # a signal before anything was sent: send again, as Python's socket does
        n = send_bytes(lk[LK.FD], tx)
    if n < 0:
        lk[LK.LINK_ERRORS] += 1
        lk[LK.LAST_ERRNO] = -n
        lk[LK.LAST_FAULT] = _F_SEND
        return _ERROR
    lk[LK.TX] += 1
    return _OK


@jit
def link_write(link: Link, dp_kgcm2: float) -> int:
    """The Δp command for the coming period, clipped to ±DP_LIMIT_KGCM2 whatever the caller
    computed; a non-finite Δp sends 0 with the safe-state flag and is an ERROR."""
    lk = link.lk
    if lk[LK.ACTIVE] == 0:
        lk[LK.LAST_FAULT] = _F_INACTIVE
        return _ERROR
    if math.isfinite(dp_kgcm2):
        return link_send(link, min(max(dp_kgcm2, -DP_LIMIT_KGCM2), DP_LIMIT_KGCM2), 0)
    link_send(link, 0.0, _SAFE)
    lk[LK.LAST_FAULT] = _F_BAD
    return _ERROR


@jit
def ack_overdue(link: Link, now_ns: int) -> bool:
    """Whether the oldest unacknowledged command was sent more than the timeout ago."""
    lk = link.lk
    pending = lk[LK.SENT_SEQ] - lk[LK.ACKED_SEQ]
    if pending <= 0:
        return False
    ring = link.send_t_ns.shape[0]
    if pending >= ring:  # its send time was overwritten: older than the ring spans
        return True
    return now_ns - link.send_t_ns[(lk[LK.ACKED_SEQ] + 1) & (ring - 1)] > lk[LK.TIMEOUT_NS]


@jit
def record_rtt(link: Link, rtt_s: float) -> None:
    lk = link.lk
    link.rtt_s[lk[LK.RTT_COUNT] % link.rtt_s.shape[0]] = rtt_s
    lk[LK.RTT_COUNT] += 1
    link.lkf[LKF.RTT_LAST_S] = rtt_s


@jit
def accept_seq(link: Link, seq: int) -> bool:
    """Sequence bookkeeping of one sensor datagram; True if it is the newest so far."""
    lk = link.lk
    newest = lk[LK.NEWEST_SEQ]
    seen = link.seen_seq
    slot = seq & (ORDER_WINDOW - 1)
    if newest < 0 or seq > newest:
        if newest >= 0:
            lk[LK.LOST] += seq - newest - 1
        lk[LK.NEWEST_SEQ] = seq
        seen[slot] = seq
        return True
    if seq == newest or seen[slot] == seq:
        lk[LK.DUPLICATE] += 1
    elif newest - seq < ORDER_WINDOW:
        seen[slot] = seq
        lk[LK.OUT_OF_ORDER] += 1
        lk[LK.LOST] -= 1  # counted lost when the gap opened; it was only late
    else:
        lk[LK.OUT_OF_ORDER] += 1  # older than the window: cannot tell, and too old to matter
    return False


@jit
def link_poll(link: Link) -> int:
    """Receive every pending sensor datagram (no waiting); the number of new newest ones.

    The kernel stamps each datagram on arrival (SO_TIMESTAMPNS): round trips are then exact even
    though the loop reads only once per control period (the host's clock on receipt without one).
    """
    lk = link.lk
    fd = lk[LK.FD]
    if fd < 0:
        return 0
    rx, newest = link.rx, link.newest
    n_new = 0
    while True:
        n = recvmsg_into(fd, rx, link.control)
        if n < 0:
            if n == -EINTR:
                continue
            if n == -EAGAIN:
                break
            lk[LK.LINK_ERRORS] += 1
            lk[LK.LAST_ERRNO] = -n
            if n == -ECONNREFUSED:  # an ICMP error from an earlier send, reported once
                continue
            break
        now = monotonic_ns()
        if n != SENSOR_SIZE:
            lk[LK.MALFORMED] += 1
            continue
        if rx[:4].view(np.uint32)[0] != MAGIC_SENSOR_U32 or rx[_SN_VERSION] != VERSION:
            lk[LK.MALFORMED] += 1
            continue
        words = rx[:SENSOR_SIZE].view(np.int64)
        if words[_SN_SESSION] != lk[LK.SESSION]:
            lk[LK.FOREIGN] += 1
            continue
        lk[LK.RX] += 1
        lk[LK.LAST_RX_NS] = now
        if not accept_seq(link, words[_SN_SEQ]):
            continue
        n_new += 1
        newest[:] = rx[:SENSOR_SIZE]
        lk[LK.NEWEST_FLAGS] = rx[_SN_FLAGS]
        lk[LK.FRESH] = 1
        ack = words[_SN_ACK]
        if lk[LK.ACKED_SEQ] < ack <= lk[LK.SENT_SEQ]:
            ring = link.send_t_ns.shape[0]
            if lk[LK.SENT_SEQ] - ack < ring:
                stamp = kernel_stamp_ns(link.control)
                if stamp != 0:
                    record_rtt(link, (stamp - link.send_wall_ns[ack & (ring - 1)]) * 1e-9)
                else:
                    record_rtt(link, (now - link.send_t_ns[ack & (ring - 1)]) * 1e-9)
            lk[LK.ACKED_SEQ] = ack
        if ack_overdue(link, now):
            lk[LK.LATE] += 1
    return n_new


@jit
def link_read(link: Link, out: Any) -> int:
    """Drain the socket; fill `out` from the newest sensor datagram if one arrived since the last
    read (a Status: NO_DATA if none; ERROR on a timeout of the data or of an acknowledgement, or
    the device's own safe state; the frame is then left as it was)."""
    lk = link.lk
    if lk[LK.ACTIVE] == 0:
        lk[LK.LAST_FAULT] = _F_INACTIVE
        return _ERROR
    link_poll(link)
    now = monotonic_ns()
    fault = 0
    if now - lk[LK.LAST_RX_NS] > lk[LK.TIMEOUT_NS]:
        fault = _F_RX_TIMEOUT
    elif ack_overdue(link, now):
        fault = _F_ACK_TIMEOUT
    elif lk[LK.NEWEST_FLAGS] & _DEVICE_CMD_TIMEOUT:
        fault = _F_DEVICE_SAFE
    if fault != 0:
        lk[LK.FRESH] = 0
        lk[LK.LAST_FAULT] = fault
        lk[LK.ERROR_READS] += 1
        return _ERROR
    if lk[LK.FRESH] == 0:
        lk[LK.NO_DATA_READS] += 1
        return _NO_DATA
    newest = link.newest
    words = newest.view(np.int64)
    reals = newest.view(np.float64)
    out[_ANGLE] = newest.view(np.int32)[_SN_ENCODER] * link.lkf[LKF.RAD_PER_COUNT]
    out[_P1] = reals[_SN_P1]
    out[_P2] = reals[_SN_P2]
    out[_F1] = reals[_SN_F1]
    out[_F2] = reals[_SN_F2]
    out[_DEVICE_T] = words[_SN_DEVICE_T] * 1e-9
    out[_ANGLE_TRUE] = math.nan  # the real joint has no ground truth
    lk[LK.FRESH] = 0
    lk[LK.OK_READS] += 1
    return _OK


@jit
def newest_dp_kgcm2(link: Link) -> float:
    """The Δp the device reported applying in the newest sensor datagram (NaN before one)."""
    if link.lk[LK.NEWEST_SEQ] < 0:
        return math.nan
    return link.newest.view(np.float64)[_SN_DP]


def warm_up() -> None:
    """Compile (or load from the cache) every function above, on a scratch link with no socket."""
    link = new_link(8, 2, 1, 1.0)
    link_poll(link)
    link_read(link, np.zeros(len(S)))
    link_write(link, 0.0)
    link_send(link, 0.0, 0)
    record_rtt(link, 0.0)
    newest_dp_kgcm2(link)
