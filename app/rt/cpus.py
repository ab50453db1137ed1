"""Which CPU the real-time loop takes and which the other processes keep to.

The loop spins on its CPU at SCHED_FIFO for most of each 0.5 ms period; a normal process
that the scheduler places there waits for the gaps, which put 10 ms tails on the API
server's replies. So the supervisor keeps every other child off the loop's CPU (the usual
"housekeeping CPUs" split of real-time Linux), as far as the machine has more than one.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)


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
