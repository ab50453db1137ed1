"""Stopping a child process the one way softarm does: SIGTERM, a grace period, then SIGKILL."""

from __future__ import annotations

import ctypes
import signal
import subprocess

_PR_SET_PDEATHSIG = 1
_libc = ctypes.CDLL(None, use_errno=True)  # loaded here: a forked child must not load libraries


def die_with_parent() -> None:
    """For Popen(preexec_fn=...): the child gets SIGTERM when its parent dies, however it dies (a
    bench's burner or emulator never outlives the bench, at 100 % of a CPU or at SCHED_FIFO)."""
    _libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)


def terminate(proc: subprocess.Popen[bytes], timeout_s: float) -> int:
    """SIGTERM `proc` (if it runs), wait up to timeout_s, kill it if it has not stopped; its exit status.

    SIGTERM first because every softarm process stops safely on it (the control loop ramps to the
    safe state, the emulator writes its counters)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    return int(proc.returncode)
