"""What compiled loop code needs of the machine: libc's CLOCK_MONOTONIC, read and slept on, a fence,
its parent's pid and a non-blocking read (a signal's wake-up byte).

numba cannot call `time.perf_counter_ns`; these intrinsics emit calls to libc's `clock_gettime`
and `clock_nanosleep` by name, so the machine code caches (a ctypes pointer would be an address
baked into it, and numba refuses to cache that). The clock is the one Python's `perf_counter_ns`
and `monotonic_ns` read on Linux, so compiled and interpreted code share deadlines.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

from drivers._jit import jit

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
_NS = 1_000_000_000

_I32 = ir.IntType(32)
_I64 = ir.IntType(64)
_TIMESPEC = ir.LiteralStructType([_I64, _I64])  # struct timespec on 64-bit Linux: tv_sec, tv_nsec


@intrinsic
def _monotonic_ns(typingctx: Any) -> tuple[Any, Any]:
    """CLOCK_MONOTONIC in ns (the clock of time.perf_counter_ns)."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        fnty = ir.FunctionType(_I32, [_I32, _TIMESPEC.as_pointer()])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
        ts = cgutils.alloca_once(builder, _TIMESPEC)
        builder.call(fn, [_I32(CLOCK_MONOTONIC), ts])
        sec = builder.load(builder.gep(ts, [_I32(0), _I32(0)]))
        nsec = builder.load(builder.gep(ts, [_I32(0), _I32(1)]))
        return builder.add(builder.mul(sec, _I64(_NS)), nsec)

    return types.int64(), codegen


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
