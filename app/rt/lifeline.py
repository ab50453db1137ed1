"""Children that never outlive their supervisor unattended.

The supervisor starts each child with PR_SET_PDEATHSIG = SIGTERM (set between fork and exec,
where a parent already gone is noticed at once), so the kernel tells the child when the
supervisor dies, however it dies; each child then stops as on SIGTERM (the control process
ramps to the safe state and ends its runs as aborted, the recorder writes what it can still
read, the servers close). PDEATHSIG has corner cases (it follows the thread that forked, and a
child may be in a state where the signal does not stop it), so each child also watches its
parent pid, named in SOFTARM_SUPERVISOR_PID: the control loop and the recorder in their own
polls, the servers in a small thread (`watch`).
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import threading
import time
from collections.abc import Callable

log = logging.getLogger(__name__)

ENV = "SOFTARM_SUPERVISOR_PID"
PR_SET_PDEATHSIG = 1
_libc = ctypes.CDLL(None, use_errno=True)  # loaded here: a forked child must not load libraries


def preexec(parent_pid: int) -> Callable[[], None]:
    """For Popen(preexec_fn=...): SIGTERM when the parent dies; exit at once if it already has."""

    def in_child() -> None:
        _libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        if os.getppid() != parent_pid:
            os._exit(1)

    return in_child


def supervisor_pid() -> int | None:
    """The supervisor that started this process, while it is still the parent (else None)."""
    raw = os.environ.get(ENV, "")
    if not raw.isdigit():
        return None
    pid = int(raw)
    if os.getppid() != pid:  # inherited from an ancestor, or the parent is already gone
        return None
    return pid


def orphaned(parent_pid: int | None) -> bool:
    """True once the supervisor `parent_pid` is no longer this process's parent (it died)."""
    return parent_pid is not None and os.getppid() != parent_pid


def watch(interval_s: float = 0.25, grace_s: float = 10.0) -> threading.Thread | None:
    """In a server process: SIGTERM this process when its supervisor dies; exit if that does not stop it."""
    parent = supervisor_pid()
    if parent is None:
        return None

    def run() -> None:
        while not orphaned(parent):
            time.sleep(interval_s)
        log.warning("supervisor (pid %d) is gone: stopping", parent)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(grace_s)
        log.error("still running %.0f s after the supervisor died: exiting", grace_s)
        os._exit(1)

    t = threading.Thread(target=run, name="lifeline", daemon=True)
    t.start()
    return t
