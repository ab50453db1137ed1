"""The testbed's UDP wire format, defined once for the driver and the emulator.

Two fixed-size little-endian datagrams (docs/testbed-protocol.md): the controller sends one
COMMAND per control tick, the device streams one SENSOR per device tick. The `struct.Struct`
objects below are the single source of truth for the layouts; the named tuples are for code
that is not on the per-tick path (tests, logging, the emulator's bookkeeping).
"""

from __future__ import annotations

import enum
import select
import socket
import struct
from typing import Final, NamedTuple

VERSION: Final = 1
"""Protocol version, carried by both datagrams; any change to a layout or a field's meaning bumps it."""

MAGIC_COMMAND: Final = b"SACM"  # Soft Arm CoMmand
MAGIC_SENSOR: Final = b"SASN"  # Soft Arm SeNsor

COMMAND = struct.Struct("<4sBBHQQdQ")
"""COMMAND, 40 bytes: magic, version, flags, reserved, session, seq, dp_kgcm2, host_t_ns."""

SENSOR = struct.Struct("<4sBBHQQQQiIddddd")
"""SENSOR, 88 bytes: magic, version, flags, reserved, session, seq, ack_seq, device_t_ns,
encoder_counts, reserved, p1_kgcm2, p2_kgcm2, f1_n, f2_n, dp_applied_kgcm2."""

COMMAND_SIZE: Final = 40
SENSOR_SIZE: Final = 88
assert COMMAND.size == COMMAND_SIZE and SENSOR.size == SENSOR_SIZE


def _offsets(st: struct.Struct) -> tuple[int, ...]:
    """Each field's byte offset in a layout (what compiled code reads and writes by)."""
    fmt, codes, out = st.format[0], st.format[1:], []
    i = 0
    while i < len(codes):
        j = i
        while codes[j].isdigit():
            j += 1
        out.append(struct.calcsize(fmt + codes[:i]))
        i = j + 1
    return tuple(out)


COMMAND_AT: Final = _offsets(COMMAND)
"""COMMAND's field offsets, bytes (in the order of the CM_ positions below)."""
SENSOR_AT: Final = _offsets(SENSOR)
"""SENSOR's field offsets, bytes (in the order of the SN_ positions below)."""
MAGIC_COMMAND_U32: Final = int.from_bytes(MAGIC_COMMAND, "little")
MAGIC_SENSOR_U32: Final = int.from_bytes(MAGIC_SENSOR, "little")

# Field positions in the tuples COMMAND.unpack / SENSOR.unpack return (the emulator indexes the
# raw tuple instead of building a named tuple), and in COMMAND_AT / SENSOR_AT.
CM_MAGIC, CM_VERSION, CM_FLAGS, CM_RESERVED, CM_SESSION, CM_SEQ, CM_DP, CM_HOST_T = range(8)
(
    SN_MAGIC,
    SN_VERSION,
    SN_FLAGS,
    SN_RESERVED,
    SN_SESSION,
    SN_SEQ,
    SN_ACK,
    SN_DEVICE_T,
    SN_ENCODER,
    SN_RESERVED2,
    SN_P1,
    SN_P2,
    SN_F1,
    SN_F2,
    SN_DP_APPLIED,
) = range(15)

DEVICE_PERIOD_S: Final = 0.0005
"""The device's own tick: it samples, applies the newest command and sends one SENSOR at 2 kHz."""
DEVICE_CMD_TIMEOUT_S: Final = 0.050
"""Without a command for longer than this the device holds Δp = 0 on its own (its safe state)."""
DEVICE_CLIENT_TIMEOUT_S: Final = 1.0
"""Without a command for longer than this the device stops streaming to the client."""
DEFAULT_STEPS_PER_TURN: Final = 8000
"""The testbed's optical encoder (paper, section 2)."""
DEFAULT_PORT: Final = 47100
"""The device's UDP port unless configured otherwise."""


class CommandFlag(enum.IntFlag):
    """Bits of COMMAND.flags."""

    SAFE_STATE = 0x01
    """The host asks for the safe state: the device applies Δp = 0 whatever dp_kgcm2 says."""


class DeviceFlag(enum.IntFlag):
    """Bits of SENSOR.flags: the device's state when it took the sample."""

    SAFE_STATE = 0x01
    """The device holds Δp = 0 (requested by the host, or after a command timeout)."""
    CMD_TIMEOUT = 0x02
    """No command for longer than DEVICE_CMD_TIMEOUT_S: the device went to its safe state by itself."""
    DP_CLIPPED = 0x04
    """The applied command was outside the valve's range and was clipped (or was not finite)."""


class ProtocolError(ValueError):
    """A datagram that is not a valid message of this protocol version."""


class Command(NamedTuple):
    """One COMMAND datagram: the Δp reference for the coming control period."""

    session: int  # u64, random per driver session, never 0
    seq: int  # u64, 1, 2, 3, ... within a session
    dp_kgcm2: float  # valve reference Δp, kg/cm² (muscle 1 at p0 − Δp, muscle 2 at p0 + Δp)
    flags: int = 0  # CommandFlag bits
    host_t_ns: int = 0  # host monotonic clock at sending, ns (informational)


class Sensor(NamedTuple):
    """One SENSOR datagram: a sample of the joint's sensors and what the device applied."""

    session: int  # session of the command being applied (0 before any)
    seq: int  # u64, the device's datagram counter (+1 per device tick, lost ones included)
    ack_seq: int  # seq of the newest command the device has applied (0: none)
    device_t_ns: int  # device clock at the sample, ns
    encoder_counts: int  # i32, encoder position, counts from the zero position
    p1_kgcm2: float
    p2_kgcm2: float
    f1_n: float
    f2_n: float
    dp_applied_kgcm2: float  # the Δp the valves are driven with now
    flags: int = 0  # DeviceFlag bits


def pack_command(cmd: Command) -> bytes:
    """Encode a COMMAND datagram."""
    return COMMAND.pack(MAGIC_COMMAND, VERSION, cmd.flags, 0, cmd.session, cmd.seq, cmd.dp_kgcm2, cmd.host_t_ns)


def pack_command_into(
    buf: bytearray | memoryview, session: int, seq: int, dp_kgcm2: float, flags: int, host_t_ns: int
) -> None:
    """Encode a COMMAND into a preallocated buffer (tests and tools; the driver's per-tick path is
    drivers/testbed/link.py, by COMMAND_AT)."""
    COMMAND.pack_into(buf, 0, MAGIC_COMMAND, VERSION, flags, 0, session, seq, dp_kgcm2, host_t_ns)


def unpack_command(data: bytes | bytearray | memoryview) -> Command:
    """Decode a COMMAND datagram; ProtocolError if its size, magic or version is wrong."""
    if len(data) != COMMAND_SIZE:
        raise ProtocolError(f"COMMAND: {len(data)} bytes, expected {COMMAND_SIZE}")
    t = COMMAND.unpack(data)
    _check(t[CM_MAGIC], t[CM_VERSION], MAGIC_COMMAND)
    return Command(t[CM_SESSION], t[CM_SEQ], t[CM_DP], t[CM_FLAGS], t[CM_HOST_T])


def pack_sensor(s: Sensor) -> bytes:
    """Encode a SENSOR datagram."""
    buf = bytearray(SENSOR_SIZE)
    pack_sensor_into(buf, s)
    return bytes(buf)


def pack_sensor_into(buf: bytearray | memoryview, s: Sensor) -> None:
    """Encode a SENSOR into a preallocated buffer."""
    SENSOR.pack_into(
        buf,
        0,
        MAGIC_SENSOR,
        VERSION,
        s.flags,
        0,
        s.session,
        s.seq,
        s.ack_seq,
        s.device_t_ns,
        s.encoder_counts,
        0,
        s.p1_kgcm2,
        s.p2_kgcm2,
        s.f1_n,
        s.f2_n,
        s.dp_applied_kgcm2,
    )


def unpack_sensor(data: bytes | bytearray | memoryview) -> Sensor:
    """Decode a SENSOR datagram; ProtocolError if its size, magic or version is wrong."""
    if len(data) != SENSOR_SIZE:
        raise ProtocolError(f"SENSOR: {len(data)} bytes, expected {SENSOR_SIZE}")
    t = SENSOR.unpack(data)
    _check(t[SN_MAGIC], t[SN_VERSION], MAGIC_SENSOR)
    return Sensor(
        session=t[SN_SESSION],
        seq=t[SN_SEQ],
        ack_seq=t[SN_ACK],
        device_t_ns=t[SN_DEVICE_T],
        encoder_counts=t[SN_ENCODER],
        p1_kgcm2=t[SN_P1],
        p2_kgcm2=t[SN_P2],
        f1_n=t[SN_F1],
        f2_n=t[SN_F2],
        dp_applied_kgcm2=t[SN_DP_APPLIED],
        flags=t[SN_FLAGS],
    )


def _check(magic: bytes, version: int, expected: bytes) -> None:
    if magic != expected:
        raise ProtocolError(f"magic {magic!r}, expected {expected!r}")
    if version != VERSION:
        raise ProtocolError(f"version {version}, this side speaks {VERSION}")


def wait_readable(sock: socket.socket, timeout_s: float) -> bool:
    """Whether `sock` has a datagram within timeout_s (s). poll(2), not select(2): select fails for
    a descriptor above 1023, which a process with many files open (a server, a test run) may get."""
    waiter = select.poll()
    waiter.register(sock, select.POLLIN)
    return bool(waiter.poll(max(timeout_s, 0.0) * 1e3))
