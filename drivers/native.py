"""What compiled code needs of the machine: libc's clocks (CLOCK_MONOTONIC read and slept on,
CLOCK_REALTIME), a fence, the parent's pid, a non-blocking read (a signal's wake-up byte) and a
datagram socket's send and recvmsg (the testbed's link, with the kernel's receive stamps).

numba cannot call `time.perf_counter_ns` or a socket's methods; these intrinsics emit calls to
libc's functions by name, so the machine code caches (a ctypes pointer would be an address baked
into it, and numba refuses to cache that). CLOCK_MONOTONIC is the clock Python's `perf_counter_ns`
and `monotonic_ns` read on Linux, so compiled and interpreted code share deadlines.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import numpy as np
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

from drivers.jit import jit

CLOCK_REALTIME = 0
CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
MSG_DONTWAIT = 0x40
SOL_SOCKET = 1
SO_TIMESTAMPNS = 35  # Linux: stamp each datagram with the kernel's receive time, CLOCK_REALTIME
SCM_TIMESTAMPNS = SO_TIMESTAMPNS  # the ancillary message that carries the stamp
EAGAIN = 11
EINTR = 4
ECONNREFUSED = 111
_NS = 1_000_000_000

_I8P = ir.IntType(8).as_pointer()
_I32 = ir.IntType(32)
_I64 = ir.IntType(64)
_TIMESPEC = ir.LiteralStructType([_I64, _I64])  # struct timespec on 64-bit Linux: tv_sec, tv_nsec
_IOVEC = ir.LiteralStructType([_I8P, _I64])  # struct iovec: iov_base, iov_len
# struct msghdr on 64-bit Linux: name, namelen, iov, iovlen, control, controllen, flags (LLVM pads
# as the C ABI does: namelen and flags are followed by 4 bytes).
_MSGHDR = ir.LiteralStructType([_I8P, _I32, _IOVEC.as_pointer(), _I64, _I8P, _I64, _I32])


def _clock_ns(builder: Any, clock: int) -> Any:
    """clock_gettime(clock) as int64 ns."""
    fnty = ir.FunctionType(_I32, [_I32, _TIMESPEC.as_pointer()])
    fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
    ts = cgutils.alloca_once(builder, _TIMESPEC)
    builder.call(fn, [_I32(clock), ts])
    sec = builder.load(builder.gep(ts, [_I32(0), _I32(0)]))
    nsec = builder.load(builder.gep(ts, [_I32(0), _I32(1)]))
    return builder.add(builder.mul(sec, _I64(_NS)), nsec)


def _minus_errno(builder: Any) -> Any:
    """−errno as int64 (libc's thread-local errno, through __errno_location)."""
    fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_I32.as_pointer(), []), "__errno_location")
    return builder.neg(builder.sext(builder.load(builder.call(fn, [])), _I64))


def _bytes_of(context: Any, builder: Any, aryty: Any, ary: Any) -> tuple[Any, Any]:
    """A contiguous array's data pointer (as char*) and its size in bytes."""
    a = context.make_array(aryty)(context, builder, ary)
    itemsize = context.get_abi_sizeof(context.get_data_type(aryty.dtype))
    return builder.bitcast(a.data, _I8P), builder.mul(a.nitems, _I64(itemsize))


@intrinsic
def _monotonic_ns(typingctx: Any) -> tuple[Any, Any]:
    """CLOCK_MONOTONIC in ns (the clock of time.perf_counter_ns)."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return _clock_ns(builder, CLOCK_MONOTONIC)

    return types.int64(), codegen


@intrinsic
def _realtime_ns(typingctx: Any) -> tuple[Any, Any]:
    """CLOCK_REALTIME in ns (the clock of time.time_ns, and of the kernel's receive stamps)."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return _clock_ns(builder, CLOCK_REALTIME)

    return types.int64(), codegen


@intrinsic
def _send_bytes(typingctx: Any, fd: Any, buf: Any) -> tuple[Any, Any]:
    """send(fd, buf, its size, MSG_DONTWAIT) on a connected socket: bytes sent, or −errno."""
    if not (isinstance(buf, types.Array) and buf.layout == "C"):
        return None  # type: ignore[return-value]

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        data, size = _bytes_of(context, builder, signature.args[1], args[1])
        fnty = ir.FunctionType(_I64, [_I32, _I8P, _I64, _I32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "send")
        n = builder.call(fn, [builder.trunc(args[0], _I32), data, size, _I32(MSG_DONTWAIT)])
        return builder.select(builder.icmp_signed("<", n, _I64(0)), _minus_errno(builder), n)

    return types.int64(types.int64, buf), codegen


@intrinsic
def _recvmsg_into(typingctx: Any, fd: Any, buf: Any, control: Any) -> tuple[Any, Any]:
    """recvmsg(fd, MSG_DONTWAIT) of one datagram into buf, its ancillary data into control
    (zeroed first, so an absent stamp reads as 0): the datagram's size, or −errno. A datagram
    larger than buf is truncated, and its size is then buf's: size buf above any valid one."""
    if not all(isinstance(a, types.Array) and a.layout == "C" for a in (buf, control)):
        return None  # type: ignore[return-value]

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        data, size = _bytes_of(context, builder, signature.args[1], args[1])
        ctrl, ctrl_size = _bytes_of(context, builder, signature.args[2], args[2])
        cgutils.memset(builder, ctrl, ctrl_size, 0)
        iov = cgutils.alloca_once(builder, _IOVEC)
        builder.store(data, builder.gep(iov, [_I32(0), _I32(0)]))
        builder.store(size, builder.gep(iov, [_I32(0), _I32(1)]))
        hdr = cgutils.alloca_once(builder, _MSGHDR)
        for i, v in enumerate((ir.Constant(_I8P, None), _I32(0), iov, _I64(1), ctrl, ctrl_size, _I32(0))):
            builder.store(v, builder.gep(hdr, [_I32(0), _I32(i)]))
        fnty = ir.FunctionType(_I64, [_I32, _MSGHDR.as_pointer(), _I32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "recvmsg")
        n = builder.call(fn, [builder.trunc(args[0], _I32), hdr, _I32(MSG_DONTWAIT)])
        return builder.select(builder.icmp_signed("<", n, _I64(0)), _minus_errno(builder), n)

    return types.int64(types.int64, buf, control), codegen


@intrinsic
def _sleep_until_ns(typingctx: Any, deadline_ns: Any) -> tuple[Any, Any]:
    """clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME) to an absolute deadline; returns its error
    code (0, or EINTR when a signal woke it: the caller's spin finishes the wait)."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        fnty = ir.FunctionType(_I32, [_I32, _I32, _TIMESPEC.as_pointer(), _TIMESPEC.as_pointer()])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_nanosleep")
        ts = cgutils.alloca_once(builder, _TIMESPEC)
        (deadline,) = args
        builder.store(builder.sdiv(deadline, _I64(_NS)), builder.gep(ts, [_I32(0), _I32(0)]))
        builder.store(builder.srem(deadline, _I64(_NS)), builder.gep(ts, [_I32(0), _I32(1)]))
        null = ir.Constant(_TIMESPEC.as_pointer(), None)
        return builder.call(fn, [_I32(CLOCK_MONOTONIC), _I32(TIMER_ABSTIME), ts, null])

    return types.int32(types.int64), codegen


@intrinsic
def _store_fence(typingctx: Any) -> tuple[Any, Any]:
    """A release fence: stores before it are not moved after it (a seqlock's or the ring's order)."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        builder.fence("release")
        return context.get_dummy_value()

    return types.none(), codegen


@intrinsic
def _getppid(typingctx: Any) -> tuple[Any, Any]:
    """The parent's pid (the supervisor's, until it dies: then the reaper's)."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_I32, []), "getppid")
        return builder.sext(builder.call(fn, []), _I64)

    return types.int64(), codegen


@intrinsic
def _read_byte(typingctx: Any, fd: Any) -> tuple[Any, Any]:
    """read(fd, &byte, 1): 1 if a byte was there, 0 at its end, −1 if none (a non-blocking fd)."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        i8p = ir.IntType(8).as_pointer()
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_I64, [_I32, i8p, _I64]), "read")
        byte = cgutils.alloca_once(builder, ir.IntType(8))
        return builder.call(fn, [builder.trunc(args[0], _I32), byte, _I64(1)])

    return types.int64(types.int64), codegen


# The intrinsics as compiled code calls them (numba resolves these names to the same objects).
monotonic_ns = cast("Callable[[], int]", _monotonic_ns)
realtime_ns = cast("Callable[[], int]", _realtime_ns)
send_bytes = cast("Callable[[int, Any], int]", _send_bytes)
recvmsg_into = cast("Callable[[int, Any, Any], int]", _recvmsg_into)
sleep_until_ns = cast("Callable[[int], int]", _sleep_until_ns)
store_fence = cast("Callable[[], None]", _store_fence)
getppid = cast("Callable[[], int]", _getppid)
read_byte = cast("Callable[[int], int]", _read_byte)


@jit
def signalled(fd: int) -> bool:
    """A signal arrived since the last call: Python's C handler wrote its byte to the wake-up fd
    (signal.set_wakeup_fd); the Python handler runs once the compiled loop returns. fd < 0: never."""
    if fd < 0:
        return False
    got = False
    while read_byte(fd) > 0:
        got = True
    return got


@jit
def orphaned(parent_pid: int) -> bool:
    """The process's parent is no longer parent_pid (app.rt.lifeline's test); 0: none to watch."""
    return parent_pid > 0 and getppid() != parent_pid


@jit
def wait_until(deadline_ns: int, margin_ns: int) -> int:
    """Sleep on the absolute deadline less margin_ns, then spin to it (a sleep alone wakes late);
    returns the wake time, ns."""
    if deadline_ns - margin_ns > monotonic_ns():
        sleep_until_ns(deadline_ns - margin_ns)
    now = monotonic_ns()
    while now < deadline_ns:
        now = monotonic_ns()
    return now


@jit
def now_ns() -> int:
    """monotonic_ns for interpreted callers (tests, the bench)."""
    return monotonic_ns()


@jit
def kernel_stamp_ns(control: Any) -> int:
    """The SCM_TIMESTAMPNS in a recvmsg's ancillary data (CLOCK_REALTIME ns), or 0 without one.

    control is recvmsg_into's uint8 buffer; its first cmsghdr is read (len, level, type, then
    the struct timespec at 16: the only option this socket sets)."""
    if control.shape[0] < 32:
        return 0
    words = control[:32].view(np.int64)
    head = control[8:16].view(np.int32)
    if words[0] < 32 or head[0] != SOL_SOCKET or head[1] != SCM_TIMESTAMPNS:
        return 0
    return words[2] * _NS + words[3]
