"""Process management for `softarm run`: start the children in order, watch, restart, stop.

The control process comes first and is judged by its heartbeat in shared memory; the
readers (recorder, and later the API server and the 3D view) follow once it publishes,
and are judged by being alive. A dead reader is restarted; a dead or hung control process
is killed, reported and restarted, which brings it back in the safe state (a new process
starts with the controller off and nothing moving). SIGTERM or Ctrl-C stops everything,
the control process first so the joint ramps to the safe state, and leaves no segment.

Before anything starts, `claim` takes the segment for this supervisor and checks that its
ports and its rig are free: a second softarm on the same segment, port or testbed refuses in
one line and touches nothing of the first. The supervisor only ever removes a segment its own
control child wrote. Its children die with it (app.rt.lifeline): none is left unattended.
Each child's stderr goes to <log_dir>/<segment>/<child>.log: softarms sharing a data dir
keep their logs apart, so a failed start reports its own child's last line.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from app.errors import UsageError
from app.rt import lifeline, locks, shm
from app.settings import Settings, load_settings
from drivers.process import terminate
from drivers.realtime import housekeeping_cpus, pin

log = logging.getLogger(__name__)

VIEWER_HOST = "127.0.0.1"  # the 3D view listens on localhost only (the API server proxies it)


@dataclass
class Child:
    """One managed process."""

    name: str
    argv: list[str]
    control: bool = False  # the real-time process (health by heartbeat)
    proc: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    started_at: float = 0.0
    log_start: int = 0  # the size of its log when this start began: what it wrote since is its own

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


def softarm_argv(*args: str) -> list[str]:
    """The installed `softarm` command beside this interpreter (children share its environment)."""
    script = Path(sys.executable).parent / "softarm"
    return [str(script), *args] if script.exists() else [sys.executable, "-m", "backend.cli", *args]


@dataclass
class Supervisor:
    """Runs a control process and its readers on one segment."""

    segment: str
    children: list[Child]
    events_path: Path | None = None
    heartbeat_timeout_s: float = 1.0
    start_timeout_s: float = 60.0
    log_dir: Path | None = None  # each child's stderr in log_dir/<segment>/<child>.log
    events: list[dict[str, Any]] = field(default_factory=list)
    on_event: Callable[[dict[str, Any]], None] | None = None
    env: dict[str, str] | None = None
    settings: Settings | None = None  # the children's ports and data dir (default: read now)
    isolate_rt_cpu: bool = False  # keep the readers (and this process) off the loop's CPU
    ready_url: str | None = None  # the API's health URL: `on_ready` is called once it answers
    on_ready: Callable[[], None] | None = None  # what to tell the user once every child serves
    _stop: bool = False
    _all_cpus: set[int] = field(default_factory=lambda: set(os.sched_getaffinity(0)))
    _claim: list[locks.Lock] | None = None
    _control_pids: set[int] = field(default_factory=set)  # every control child's pid: whose segment is ours

    def __post_init__(self) -> None:
        if self.isolate_rt_cpu:
            pin(os.getpid(), housekeeping_cpus(self._all_cpus))

    # -- events --------------------------------------------------------------------------

    def report(self, kind: str, child: str, **details: Any) -> None:
        """Record what happened (log, the events file, the callback)."""
        event = {"utc": datetime.now(UTC).isoformat(), "event": kind, "child": child, **details,
                 "segment": self.segment}  # fmt: skip  # softarms may share a data dir
        self.events.append(event)
        level = logging.WARNING if kind in ("died", "hung", "restarted") else logging.INFO
        log.log(level, "%s %s %s", child, kind, details or "")
        if self.events_path is not None:
            self.events_path.parent.mkdir(parents=True, exist_ok=True)
            with self.events_path.open("a") as f:
                f.write(json.dumps(event) + "\n")
        if self.on_event is not None:
            self.on_event(event)

    # -- the claim -----------------------------------------------------------------------

    def claim(self, rig: str | None = None) -> None:
        """Take the segment, check the children's ports and the rig are free; UsageError if not.

        Call it before telling the user anything: a refused start has started nothing,
        written nothing and changed nothing of the instance that holds what it wanted.
        """
        if self._claim is not None:
            return
        s = self.settings or load_settings()
        names = {c.name for c in self.children}
        ports: dict[str, tuple[str, int]] = {}
        if "api" in names:
            locks.check_host("SOFTARM_HOST", s.host)
            ports["SOFTARM_PORT"] = (s.host, s.port)
        if "viewer" in names:
            ports["SOFTARM_VISER_PORT"] = (VIEWER_HOST, s.viser_port)
        self._claim = locks.claim_supervisor(self.segment, ports, rig, str(s.data_root))

    def release(self) -> None:
        """Give the segment and the data directory up (after shutdown)."""
        if self._claim is not None:
            locks.release_all(self._claim)
            self._claim = None

    # -- children ------------------------------------------------------------------------

    def log_path(self, child: Child) -> Path | None:
        """Where `child`'s stderr goes (None: inherited)."""
        return None if self.log_dir is None else self.log_dir / self.segment / f"{child.name}.log"

    def _spawn(self, child: Child) -> None:
        stderr: Any = None
        path = self.log_path(child)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            stderr = path.open("ab")
            child.log_start = stderr.tell()
        env = {**(self.env if self.env is not None else os.environ), lifeline.ENV: str(os.getpid())}
        child.proc = subprocess.Popen(child.argv, stderr=stderr, start_new_session=True, env=env,
                                      preexec_fn=lifeline.preexec(os.getpid()))  # fmt: skip
        if child.control:
            self._control_pids.add(child.proc.pid)
        if self.isolate_rt_cpu:
            # The control process picks its CPU from the whole set; the rest keep off it.
            pin(child.proc.pid, self._all_cpus if child.control else housekeeping_cpus(self._all_cpus))
        if stderr is not None:
            stderr.close()
        child.started_at = time.monotonic()

    def _wait_for_heartbeat(self, child: Child) -> bool:
        """True once the control child publishes a fresh heartbeat on the segment."""
        deadline = time.monotonic() + self.start_timeout_s
        while time.monotonic() < deadline and not self._stop:
            if not child.alive():
                return False
            try:
                seg = shm.SegmentReader(self.segment, writable=False)
                ok = seg.writer_pid == child.pid and seg.head > 0 and seg.heartbeat_age_s() < 0.5
                seg.close()
                if ok:
                    return True
            except shm.SegmentError:
                pass
            time.sleep(0.05)
        return False

    def start(self) -> None:
        """Control process first, the readers once it publishes."""
        for child in self.children:
            self._spawn(child)
            if child.control and not self._wait_for_heartbeat(child):
                self.report("failed", child.name, pid=child.pid)
                why = self._last_log_line(child)
                raise UsageError(f"{child.name} did not start publishing on /dev/shm/{self.segment}"
                                 + (f": {why}" if why else ""))  # fmt: skip
            self.report("started", child.name, pid=child.pid)

    def _served(self, deadline: float) -> bool:
        """One look, while the children are watched: True once the API answers its health check
        (the panel's URL is said then, not while the server still imports). UsageError with its
        last line if the API server ends before it ever answered (a server that cannot start does
        not start on a retry either), or if it has not answered by `deadline`."""
        if self.ready_url is None:
            return True
        import urllib.error
        import urllib.request

        api = next((c for c in self.children if c.name == "api"), None)
        if api is not None and not api.alive():
            self.report("failed", api.name, pid=api.pid)
            why = self._last_log_line(api)
            raise UsageError("api ended while starting" + (f": {why}" if why else ""))
        token = (self.env or {}).get("SOFTARM_TOKEN") or (self.settings or load_settings()).token
        request = urllib.request.Request(self.ready_url, headers={"Authorization": f"Bearer {token}"})
        try:
            with urllib.request.urlopen(request, timeout=0.5) as answer:
                if answer.status == 200:
                    return True
        except (urllib.error.URLError, OSError):
            pass
        if time.monotonic() > deadline:
            raise UsageError(f"the API server did not answer at {self.ready_url} within {self.start_timeout_s:g} s")
        return False

    def _last_log_line(self, child: Child) -> str:
        """The last line this start of a child wrote to its log (why it did not start), if any,
        without the child's own `softarm: error: ` (the supervisor's line says it once)."""
        path = self.log_path(child)
        if path is None:
            return ""
        try:
            with path.open("rb") as f:
                f.seek(child.log_start)
                lines = f.read().decode(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return lines[-1].strip().removeprefix("softarm: error: ") if lines else ""

    def _heartbeat_age(self) -> float:
        try:
            seg = shm.SegmentReader(self.segment, writable=False)
        except shm.SegmentError:
            return float("inf")
        age = seg.heartbeat_age_s()
        seg.close()
        return age

    def check(self) -> None:
        """One pass: restart what died or hung."""
        for child in self.children:
            if child.control:
                grace = time.monotonic() - child.started_at < 2.0
                hung = child.alive() and not grace and self._heartbeat_age() > self.heartbeat_timeout_s
                if child.alive() and not hung:
                    continue
                code = child.proc.poll() if child.proc is not None else None
                self.report("hung" if hung else "died", child.name, pid=child.pid, returncode=code)
                if hung and child.proc is not None:
                    child.proc.kill()
                    child.proc.wait(10)
                self._spawn(child)
                child.restarts += 1
                ok = self._wait_for_heartbeat(child)
                self.report("restarted", child.name, pid=child.pid, safe_state=ok, restarts=child.restarts)
            elif not child.alive():
                code = child.proc.poll() if child.proc is not None else None
                self.report("died", child.name, pid=child.pid, returncode=code)
                self._spawn(child)
                child.restarts += 1
                self.report("restarted", child.name, pid=child.pid, restarts=child.restarts)

    def request_stop(self, *_: object) -> None:
        self._stop = True

    def run(self, poll_s: float = 0.2) -> None:
        """Start, watch until SIGTERM/SIGINT, stop."""
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        self.claim()
        try:
            self.start()
            told = self.on_ready is None
            deadline = time.monotonic() + self.start_timeout_s
            while not self._stop:
                if not told and self._served(deadline):  # a reader that dies meanwhile is restarted below
                    told = True
                    assert self.on_ready is not None
                    self.on_ready()
                self.check()
                time.sleep(poll_s)
        finally:
            self.shutdown()
            self.release()

    def shutdown(self, timeout_s: float = 20.0) -> None:
        """Control first (it ramps to the safe state and removes its segment), then the readers."""
        ordered = [c for c in self.children if c.control] + [c for c in self.children if not c.control]
        for child in ordered:
            if child.alive() and child.proc is not None:
                terminate(child.proc, timeout_s)
                self.report("stopped", child.name, returncode=child.proc.returncode)
        path = shm.segment_path(self.segment)
        if self._left_by_own_child():  # a control process that was killed cannot remove its own
            path.unlink(missing_ok=True)
        if not path.exists():  # no segment, so no client of it: its mailbox lock goes too
            shm.MailboxLock.path_of(self.segment).unlink(missing_ok=True)

    def _left_by_own_child(self) -> bool:
        """True if the segment at the path was written by one of this supervisor's control children."""
        try:
            seg = shm.SegmentReader(self.segment, writable=False)
        except (shm.SegmentError, OSError):
            return False
        pid = seg.writer_pid
        seg.close()
        return pid in self._control_pids


def default_children(
    segment: str,
    data_dir: Path,
    control_args: list[str],
    api: bool = False,
    viewer: bool = False,
    viewer_args: tuple[str, ...] = (),
) -> list[Child]:
    """The main job's processes: control first, then the recorder, the API server, the 3D view."""
    children = [
        Child("control", softarm_argv("control", "--name", segment, *control_args), control=True),
        Child("recorder", softarm_argv("record", "--name", segment, "--data-dir", str(data_dir))),
    ]
    if api:
        children.append(Child("api", softarm_argv("api")))
    if viewer:
        children.append(Child("viewer", softarm_argv("viewer", "--segment", segment, *viewer_args)))
    return children
