"""Stopping a child process the one way softarm does: SIGTERM, a grace period, then SIGKILL."""

from __future__ import annotations

import signal
import subprocess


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
