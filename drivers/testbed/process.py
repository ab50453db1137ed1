"""The emulated testbed in a process of its own: started on a free port, stopped with its counters.

What a benchmark or a test needs from the lab's device stand-in: its address once it listens,
and on stopping what it saw (the commands, the gaps between them, its command timeouts), from
the emulator's `--stats-file`. The emulator takes its real-time settings (a device keeps its
2 kHz) unless `--no-rt` is among the options.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

from drivers.process import die_with_parent, terminate


class EmulatorProcess:
    """`python -m drivers.testbed.emulator --port 0 OPTIONS…` until stop(); `addr` is HOST:PORT.

    Args:
        options: the emulator's own options (faults, --no-rt, …).
        log: where its log goes (a file opened for writing), else nowhere.
        start_timeout_s: how long it may take to listen (its plant is compiled or loaded first).
        command: how to start it (default: this Python's `-m drivers.testbed.emulator`; `softarm
            emulate-testbed` also takes the simulator's --plant options).
    """

    def __init__(
        self,
        *options: str,
        log: BinaryIO | None = None,
        start_timeout_s: float = 60.0,
        command: Sequence[str] = (sys.executable, "-m", "drivers.testbed.emulator"),
    ) -> None:
        self._dir = Path(tempfile.mkdtemp(prefix="softarm-emulator-"))  # removed by close()
        self.port_file = self._dir / "port"
        self.stats_file = self._dir / "stats.json"
        self._counters: dict[str, Any] | None = None
        cmd = [*command, "--port", "0", "--port-file", str(self.port_file), "--stats-file", str(self.stats_file),
               *options]  # fmt: skip
        try:  # it dies with whoever started it: a device stand-in left at SCHED_FIFO would hold a CPU's share
            self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=log or subprocess.DEVNULL,
                                         preexec_fn=die_with_parent)  # fmt: skip
        except BaseException:
            shutil.rmtree(self._dir, ignore_errors=True)
            raise
        self.addr = self._wait_listening(start_timeout_s)

    def _wait_listening(self, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.port_file.exists() and (text := self.port_file.read_text().strip()):
                return f"127.0.0.1:{text}"
            if self.proc.poll() is not None:
                break
            time.sleep(0.02)
        self.kill()
        raise RuntimeError(f"the testbed emulator did not start (exit status {self.proc.returncode})")

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> int | None:
        return self.proc.poll()

    def wait(self, timeout_s: float | None = None) -> int:
        return self.proc.wait(timeout_s)

    def send_signal(self, signum: int) -> None:
        self.proc.send_signal(signum)

    def kill(self) -> None:
        """At once, without its counters (what a device losing power looks like)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        shutil.rmtree(self._dir, ignore_errors=True)

    def stop(self, timeout_s: float = 10.0) -> dict[str, Any] | None:
        """SIGTERM, wait, and its counters (EmulatorCounters as a dict; None if it wrote none:
        killed, or died on schedule); its files are removed, the counters kept."""
        terminate(self.proc, timeout_s)
        counters = self.counters()
        shutil.rmtree(self._dir, ignore_errors=True)
        return counters

    def counters(self) -> dict[str, Any] | None:
        """What it wrote on stopping (None before that)."""
        if self._counters is None:
            try:
                self._counters = dict(json.loads(self.stats_file.read_text()))
            except (OSError, ValueError):
                return None
        return self._counters

    def close(self) -> None:
        """Stop it, if it still runs (stop() says what becomes of its files and counters)."""
        self.stop()

    def __enter__(self) -> EmulatorProcess:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
