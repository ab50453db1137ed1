"""Sweeps started from the server: each a `softarm sweep` child process, never the live loop.

The child inherits the server's CPUs (kept off the loop's by the supervisor) and writes the
sweep's files and catalog entries itself, so a finished sweep is listed from its files after a
restart of the server. A running one does not outlive the server: it is stopped (with its
pool's workers, its process group) when the server shuts down, and dies with it however the
server dies (app.rt.lifeline). A sweep.json that is not what a sweep writes (unreadable, not
JSON, a non-finite number) is listed as a failed sweep, never breaks the listing.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import signal
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.errors import one_line
from app.rt import lifeline
from app.rt.procman import softarm_argv

log = logging.getLogger(__name__)

SWEEPS = "sweeps"


def _finite(text: str) -> float:
    """json.loads' parse_float/parse_constant: a number a sweep writes (finite), else ValueError."""
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text} is not a finite number")
    return value


def load_sweep_doc(path: Path) -> Any:
    """A sweep.json as written (finite numbers only); OSError or ValueError if it is not that."""
    return json.loads(path.read_text(), parse_float=_finite, parse_constant=_finite)


@dataclass
class Job:
    sweep_id: str
    proc: subprocess.Popen[bytes]
    points: int
    stderr_path: Path


class SweepJobs:
    """The sweeps this server started, and the ones on disk."""

    def __init__(self, data_root: Path) -> None:
        self.root = data_root / SWEEPS
        self._jobs: dict[str, Job] = {}
        self._lock = threading.Lock()

    def start(self, sweep_id: str, args: list[str], points: int, data_root: Path) -> Job:
        """Launch `softarm sweep ARGS --id ID --json`, one worker per CPU this server may use."""
        logs = data_root / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        err = logs / f"sweep-{sweep_id}.log"
        workers = str(len(os.sched_getaffinity(0)))
        argv = softarm_argv("sweep", *args, "--id", sweep_id, "--json", "--workers", workers,
                            "--data-dir", str(data_root))  # fmt: skip
        env = {**os.environ, lifeline.ENV: str(os.getpid())}  # the child stops when this server dies
        with err.open("wb") as f:
            proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=f, start_new_session=True, env=env,
                                    preexec_fn=lifeline.preexec(os.getpid()))  # fmt: skip
        job = Job(sweep_id, proc, points, err)
        with self._lock:
            self._jobs[sweep_id] = job
        return job

    def status(self, sweep_id: str) -> dict[str, Any] | None:
        """running / completed / failed, or None if this id is unknown."""
        spec_path = self.root / sweep_id / "sweep.json"
        with self._lock:
            job = self._jobs.get(sweep_id)
        if job is not None and job.proc.poll() is None:
            return {"sweep_id": sweep_id, "status": "running", "points": job.points}
        if spec_path.is_file():
            try:
                spec = load_sweep_doc(spec_path)
                return {"sweep_id": sweep_id, "status": "completed", "points": spec["points"],
                        "wall_s": spec["wall_s"], "summary_url": f"/api/sweeps/{sweep_id}/summary",
                        "spec": spec}  # fmt: skip
            except (OSError, ValueError, KeyError, TypeError) as exc:  # a file we did not write, or cut short
                log.warning("sweep %s: %s unreadable: %s", sweep_id, spec_path, one_line(exc))
                return {"sweep_id": sweep_id, "status": "failed", "detail": f"sweep.json unreadable: {one_line(exc)}"}
        if job is not None:
            try:
                lines = job.stderr_path.read_text(errors="replace").strip().splitlines()
            except OSError:
                lines = []
            return {"sweep_id": sweep_id, "status": "failed", "points": job.points,
                    "detail": lines[-1] if lines else f"exit status {job.proc.returncode}"}  # fmt: skip
        return None

    def ids(self) -> list[str]:
        """Every sweep on disk or running, newest first."""
        on_disk = {p.name for p in self.root.iterdir() if p.is_dir()} if self.root.is_dir() else set()
        with self._lock:
            running = set(self._jobs)
        return sorted(on_disk | running, reverse=True)

    def summary(self, sweep_id: str) -> Path | None:
        path = self.root / sweep_id / "summary.csv"
        return path if path.is_file() else None

    def stop_all(self, timeout_s: float = 5.0) -> None:
        """Stop every running sweep and its workers (SIGTERM to its process group; SIGKILL after timeout_s)."""
        with self._lock:
            running = [j for j in self._jobs.values() if j.proc.poll() is None]
        for job in running:
            _signal_group(job.proc, signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for job in running:
            try:
                job.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(job.proc, signal.SIGKILL)
                job.proc.wait(5.0)
            log.info("sweep %s stopped (the server is stopping)", job.sweep_id)


def _signal_group(proc: subprocess.Popen[bytes], sig: signal.Signals) -> None:
    """The sweep's whole process group (it leads its own session: its pool's workers are in it)."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, sig)
