"""What a real-time process asks of the OS, and which CPU each side of the link takes.

The control loop and the testbed's emulator (the stand-in for a lab's device, which must keep
its own 2 kHz) both ask for the same things: timer slack 1 ns, SCHED_FIFO, CPUs of their own and
locked memory (`setup_realtime`). Each is granted or refused on its own, said once, and what was
granted decides how long the loop spins before each tick (`spin_us`): at SCHED_FIFO a spin on a
CPU of its own costs nothing anyone else wanted; at a normal priority it is what makes a loop
cost a core, and what it takes from the machine's other processes.

The loop takes the highest CPU (CPU 0 takes most interrupts); everything else, the emulator
included, keeps to the others (the usual "housekeeping CPUs" split of real-time Linux). A normal
process the scheduler placed on the loop's CPU waits for the gaps of its spin: measured here, the
emulator placed there got 6 ms of CPU in 60 ms, fell behind the loop's commands and tripped it.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import logging.handlers
import os
import queue
from collections.abc import Iterator
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

LOOP_PRIORITY = 50
"""SCHED_FIFO priority of the control loop."""
DEVICE_PRIORITY = 40
"""SCHED_FIFO priority of the emulated device: below the loop, should the two ever share a CPU."""

RT_SPIN_US = 400.0
"""How long before each tick the loop stops sleeping and spins, at SCHED_FIFO: a wake-up's tail
never makes a tick late, at the price of most of a CPU (which the loop has to itself)."""
NO_RT_SPIN_US = 100.0
"""The same at a normal priority (--no-rt, or SCHED_FIFO refused): there the spin is what makes the
loop cost a core (72 % of one at 400 µs, 9 % at 100 µs, measured here with the same p99 lateness,
22–25 µs), and the machine's other processes are the ones it would take it from."""


@dataclass
class RealtimeSetup:
    """What the OS granted: each a flag, and a note for what it refused."""

    fifo: bool = False
    affinity: bool = False
    mlock: bool = False
    timer_slack: bool = False
    notes: list[str] = field(default_factory=list)


def rt_cpu(allowed: set[int] | None = None) -> int:
    """The loop's CPU: the highest one allowed (CPU 0 takes most interrupts)."""
    return max(allowed if allowed is not None else os.sched_getaffinity(0))


def housekeeping_cpus(allowed: set[int] | None = None) -> set[int]:
    """Every allowed CPU but the loop's; all of them on a one-CPU machine."""
    cpus = set(allowed if allowed is not None else os.sched_getaffinity(0))
    rest = cpus - {rt_cpu(cpus)}
    return rest or cpus


def pin(pid: int, cpus: set[int]) -> bool:
    """Restrict a process to `cpus` (threads it starts later inherit it); False if refused."""
    try:
        os.sched_setaffinity(pid, cpus)
    except OSError as exc:  # the process is gone, or the mask is not permitted here
        log.warning("could not pin pid %d to CPUs %s: %s", pid, sorted(cpus), exc)
        return False
    return True


def setup_realtime(
    priority: int = LOOP_PRIORITY, cpus: set[int] | None = None, who: str = "real-time"
) -> RealtimeSetup:
    """Timer slack 1 ns, SCHED_FIFO at `priority`, the calling thread on `cpus` (default: the loop's
    CPU) and mlockall, as far as permitted; each refusal is logged once, naming `who` asked."""
    rt = RealtimeSetup()
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    pr_set_timerslack = 29
    rt.timer_slack = libc.prctl(pr_set_timerslack, 1, 0, 0, 0) == 0
    if not rt.timer_slack:
        rt.notes.append("timer slack unchanged (prctl refused)")
    try:
        os.sched_setaffinity(0, cpus if cpus is not None else {rt_cpu()})
        rt.affinity = True
    except OSError as exc:
        rt.notes.append(f"no CPU affinity ({exc})")
    try:  # children (a bench's readers) start at a normal priority: the priority is this process's alone
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
        rt.fifo = True
    except (OSError, PermissionError) as exc:
        rt.notes.append(
            f"no SCHED_FIFO ({exc}); running at normal priority, where other processes delay its "
            "ticks by milliseconds (grant CAP_SYS_NICE, or an rtprio limit, for real-time deadlines)"
        )
    mcl_current, mcl_future = 1, 2
    rt.mlock = libc.mlockall(mcl_current | mcl_future) == 0
    if not rt.mlock:
        rt.notes.append(f"memory not locked (mlockall: {os.strerror(ctypes.get_errno())})")
    for note in rt.notes:
        log.warning("%s: %s", who, note)
    return rt


WRITER_PRIORITY = DEVICE_PRIORITY - 1
"""SCHED_FIFO priority of a clock's log writer: below every clock it shares a CPU with, above the
normal processes, so that a line it holds the interpreter's lock for is written at once."""


class _Writer(logging.handlers.QueueListener):
    """The standard library's QueueListener, its thread at WRITER_PRIORITY where permitted: at a
    normal priority, preempted while formatting a line, it would hold the lock a clock waits for."""

    def _monitor(self) -> None:
        with contextlib.suppress(OSError):  # refused: it writes at a normal priority
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(WRITER_PRIORITY))
        super()._monitor()  # type: ignore[misc]


@contextlib.contextmanager
def logs_off_the_clock(cpus: set[int] | None = None) -> Iterator[None]:
    """The process's log records written by a thread of their own (`_Writer`) on `cpus` (default: the
    housekeeping CPUs): a clock's thread formats and queues them, the write waits for nobody.
    Measured on the device: a warning's write to its log file held its next commands 3.9 ms.
    Enter it before `setup_realtime`, whose priority and CPU are its thread's alone; on leaving, the
    handlers are put back first and then what was queued is written."""
    root = logging.getLogger()
    handlers = root.handlers[:]
    records: queue.SimpleQueue[logging.LogRecord] = queue.SimpleQueue()
    writer = _Writer(records, *handlers, respect_handler_level=True)
    previous = os.sched_getaffinity(0)
    with contextlib.suppress(OSError):  # not permitted here: the writer shares this thread's CPUs
        os.sched_setaffinity(0, cpus if cpus is not None else housekeeping_cpus(previous))
    try:
        writer.start()  # its thread takes this thread's CPUs now
    finally:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, previous)
    queued = logging.handlers.QueueHandler(records)
    for h in handlers:
        root.removeHandler(h)
    root.addHandler(queued)
    _WRITERS.append(writer)
    try:
        yield
    finally:
        for h in handlers:
            root.addHandler(h)
        root.removeHandler(queued)
        if writer in _WRITERS:  # not already flushed by an exit
            _WRITERS.remove(writer)
            writer.stop()  # what was queued is written, then its thread ends


_WRITERS: list[logging.handlers.QueueListener] = []


def flush_logs() -> None:
    """Write now what every `logs_off_the_clock` still holds (a process about to `os._exit`)."""
    while _WRITERS:
        _WRITERS.pop().stop()
    for h in logging.getLogger().handlers:
        h.flush()


def spin_us(rt: RealtimeSetup) -> float:
    """The loop's spin for the priority it got (not for the one it asked for)."""
    return RT_SPIN_US if rt.fifo else NO_RT_SPIN_US


__all__ = [
    "DEVICE_PRIORITY",
    "LOOP_PRIORITY",
    "NO_RT_SPIN_US",
    "RT_SPIN_US",
    "WRITER_PRIORITY",
    "RealtimeSetup",
    "flush_logs",
    "housekeeping_cpus",
    "logs_off_the_clock",
    "pin",
    "rt_cpu",
    "setup_realtime",
    "spin_us",
]
