"""Sweeps started from the server: each a `softarm sweep` child process, never the live loop.

The child inherits the server's CPUs (kept off the loop's by the supervisor) and writes the
sweep's files and catalog entries itself, so a sweep survives a restart of the server and is
listed from its files afterwards.
"""

from __future__ import annotations

import json
import os
import subprocess
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.rt.procman import softarm_argv

SWEEPS = "sweeps"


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
        with err.open("wb") as f:
            proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=f, start_new_session=True)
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
                spec = json.loads(spec_path.read_text())
                return {"sweep_id": sweep_id, "status": "completed", "points": spec["points"],
                        "wall_s": spec["wall_s"], "summary_url": f"/api/sweeps/{sweep_id}/summary",
                        "spec": spec}  # fmt: skip
            except (ValueError, KeyError, TypeError) as exc:  # a file we did not write, or cut short
                return {"sweep_id": sweep_id, "status": "failed", "detail": f"sweep.json unreadable: {exc!r}"}
        if job is not None:
            lines = job.stderr_path.read_text(errors="replace").strip().splitlines()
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
