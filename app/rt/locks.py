"""Who holds what on this machine — a segment, a testbed rig, a port — so no two softarms fight.

Each claim is an flock(2) on a file in /dev/shm/.softarm-locks/, taken without waiting. The
kernel drops it when its holder dies, however it dies, so a dead holder never blocks the next
start and a live one is never displaced. The file names its holder (pid, role, command line,
what it serves), so a refusal can say who holds it and how to stop it. Descriptors are
close-on-exec: a program it starts never inherits (and so never prolongs) its lock. A holder
removes its file while still holding it; an acquirer checks that the file it locked is still
the one at the path, so removing never lets two holders in. A holder killed with SIGKILL
cannot remove its file: every claim first removes the files no live process holds (`prune`).

Each claim takes its own lock first and only then looks at the others' (the supervisor's for
a child, the children's for a supervisor): of two processes claiming at the same moment, at
least one sees the other.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import logging
import os
import shlex
import socket
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from app.errors import UsageError
from app.rt import shm

log = logging.getLogger(__name__)

LOCK_DIRNAME = ".softarm-locks"
SUPERVISOR, CONTROL, RECORDER = "supervisor", "control", "recorder"


def lock_dir() -> Path:
    """Where the lock files live (beside the segments, so every process on the machine sees them)."""
    return shm.SHM_DIR / LOCK_DIRNAME


def segment_lock_path(name: str, role: str) -> Path:
    """The lock a segment's supervisor, its writer (role "control") or its recorder holds."""
    shm.segment_path(name)  # the same name rules as the segment itself
    return lock_dir() / f"segment-{name}.{role}"


def rig_lock_path(rig: str) -> Path:
    return lock_dir() / f"rig-{rig}"


def data_lock_path(data_dir: str | Path) -> Path:
    """The lock of a data directory's one server, keyed by its resolved path (a symlink or a
    relative spelling of the same directory is the same key)."""
    real = os.path.realpath(data_dir)
    return lock_dir() / f"data-{hashlib.sha1(real.encode()).hexdigest()[:16]}"


def rig_key(testbed_addr: str) -> str:
    """One key per testbed device, whatever its address is spelt as (localhost:P and 127.0.0.1:P agree)."""
    host, _, port = testbed_addr.rpartition(":")
    host = host.strip("[]")
    with contextlib.suppress(OSError, ValueError):  # unresolvable: its spelling is the key (the driver says why)
        host = str(socket.getaddrinfo(host, int(port), type=socket.SOCK_DGRAM)[0][4][0])
    return f"testbed-{host.replace('/', '_')}-{port}"


def rig_of(driver: str, testbed_addr: str | None) -> str | None:
    """The rig a driver drives: the testbed device at its address; None for the per-process simulator and mock."""
    return rig_key(testbed_addr) if driver == "testbed" and testbed_addr else None


def own_cmdline() -> str:
    """This process's command line as a user would type it (the script's name, not its path)."""
    argv = list(sys.argv) or ["python"]
    argv[0] = Path(argv[0]).name
    return shlex.join(argv)


def cmdline_of(pid: int) -> str:
    """Another process's command line, shortened the same way ("" if it cannot be read)."""
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return ""
    argv = [a.decode("utf-8", "replace") for a in raw.split(b"\0") if a]
    if len(argv) >= 2 and Path(argv[0]).name.startswith("python") and Path(argv[1]).name == "softarm":
        argv = argv[1:]  # the script run by its interpreter
    if argv:
        argv[0] = Path(argv[0]).name
    return shlex.join(argv)


@dataclass(frozen=True)
class Holder:
    """What a lock file says about the process holding it."""

    pid: int
    role: str
    cmdline: str = ""
    segment: str = ""
    ports: dict[str, int] = field(default_factory=dict)
    rig: str = ""
    data_dir: str = ""

    def describe(self) -> str:
        """E.g. `softarm serve (pid 12, `softarm serve --name x`; segment 'x', port 8000)`."""
        roles = {SUPERVISOR: "softarm serve/run", CONTROL: "a control process", RECORDER: "a recorder"}
        what = roles.get(self.role, "a process")
        if self.cmdline.startswith("softarm "):
            what = " ".join(self.cmdline.split()[:2])
        details = [f"pid {self.pid}"]
        if self.cmdline:
            details.append(self.cmdline)
        if self.segment:
            details.append(f"segment {self.segment!r}")
        details += [f"{k} {v}" for k, v in self.ports.items()]
        if self.data_dir:
            details.append(f"data in {self.data_dir}")
        return f"{what} ({'; '.join(details)})"


def open_locked(path: Path, flags: int = os.O_RDWR | os.O_CREAT) -> int | None:
    """An fd of `path` holding its exclusive flock, or None while another process holds it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(100):
        fd = os.open(path, flags | os.O_CLOEXEC, 0o660)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return None
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)  # its holder removed it between our open and our lock: take the new one
    raise OSError(errno.EAGAIN, f"{path}: keeps being replaced")


def _recorded_holder(path: Path) -> Holder | None:
    """The holder a lock file names, once it has written its record."""
    try:
        d = json.loads(path.read_text())
        return Holder(**{k: v for k, v in d.items() if k in Holder.__dataclass_fields__})
    except (OSError, ValueError, TypeError):
        return None


def _lock_or_holder(path: Path, wait_s: float = 0.5) -> int | Holder:
    """The lock of `path` (an fd), or the live Holder its record names.

    A lock held without a record of a live process is a claim a moment old (it writes its
    record right after locking) or a probe (holder_of, prune: it lets go at once, leaving the
    dead holder's record), so the lock is tried again for up to wait_s before its holder is
    called unknown.
    """
    deadline = time.monotonic() + wait_s
    while True:
        fd = open_locked(path)
        if fd is not None:
            return fd
        h = _recorded_holder(path)
        if h is not None and shm.pid_alive(h.pid):
            return h
        if time.monotonic() > deadline:
            return Holder(pid=0, role="unknown")
        time.sleep(0.02)


class Lock:
    """One held claim; released by release(), or by the kernel when this process dies."""

    def __init__(self, path: Path, fd: int, holder: Holder) -> None:
        self.path, self._fd, self.holder = path, fd, holder

    @classmethod
    def acquire(cls, path: Path, holder: Holder) -> Lock | Holder:
        """The lock, or (without waiting for it) the Holder of a live process that has it."""
        got = _lock_or_holder(path)
        if isinstance(got, Holder):
            return got
        os.ftruncate(got, 0)
        os.pwrite(got, json.dumps(asdict(holder)).encode(), 0)
        return cls(path, got, holder)

    def release(self) -> None:
        """Remove the file while still holding it, then let go."""
        if self._fd < 0:
            return
        with contextlib.suppress(FileNotFoundError):
            if os.stat(self.path).st_ino == os.fstat(self._fd).st_ino:
                self.path.unlink()
        os.close(self._fd)
        self._fd = -1


def holder_of(path: Path) -> Holder | None:
    """Who holds `path` now, or None if nobody (a stale file of a dead holder is removed)."""
    got = _lock_or_holder(path)
    if isinstance(got, Holder):
        return got
    Lock(path, got, Holder(pid=os.getpid(), role="probe")).release()
    return None


def prune() -> None:
    """Remove every lock file no live process holds (the files of holders killed with SIGKILL)."""
    for path in lock_dir().glob("*"):
        try:
            fd = open_locked(path, os.O_RDWR)  # never creates: a file removed meanwhile is skipped
        except OSError:
            continue
        if fd is not None:
            Lock(path, fd, Holder(pid=os.getpid(), role="probe")).release()


def live_holders(role: str) -> list[Holder]:
    """Every live holder of a segment lock of `role` (to name who has a port)."""
    out = []
    for path in sorted(lock_dir().glob(f"segment-*.{role}")):
        h = holder_of(path)
        if h is not None:
            out.append(h)
    return out


# -- claims ------------------------------------------------------------------------------


def _stop_hint(h: Holder, alternative: str) -> str:
    how = f"stop it with `kill {h.pid}`" if h.pid > 0 else "stop it"
    return f"{how}, or {alternative}" if alternative else how


def segment_busy(name: str, h: Holder) -> UsageError:
    return UsageError(f"--name {name}: segment in use by {h.describe()}; "
                      f"{_stop_hint(h, 'give this one another --name')}")  # fmt: skip


def rig_busy(rig: str, h: Holder) -> UsageError:
    return UsageError(f"--testbed-addr: the testbed ({rig}) is driven by {h.describe()}; "
                      f"{_stop_hint(h, '')} first")  # fmt: skip


def data_busy(data_dir: str, h: Holder, setting: str = "--data-dir") -> UsageError:
    return UsageError(f"{setting} {data_dir}: served by {h.describe()}; one data directory has one server "
                      f"(its queue, runs and calibrations are that server's): "
                      f"{_stop_hint(h, f'give this one another {setting}')}")  # fmt: skip


def claim_data_dir(data_dir: str, port: int) -> Lock | None:
    """What a lone API server (`softarm api`) holds for its lifetime: its data directory.

    None when this process's parent, a `softarm run`/`serve`, holds it already (it claimed it for
    its API server); UsageError (nothing taken) when another server serves the directory.
    """
    prune()
    path = data_lock_path(data_dir)
    h = holder_of(path)
    if h is not None and h.pid == os.getppid():
        return None
    me = Holder(pid=os.getpid(), role="api", cmdline=own_cmdline(), ports={"SOFTARM_PORT": port}, data_dir=data_dir)
    got = Lock.acquire(path, me)
    if isinstance(got, Holder):
        raise data_busy(data_dir, got, "SOFTARM_DATA_DIR")  # `softarm api` reads only the settings
    return got


def live_writer(name: str) -> Holder | None:
    """The live control process writing segment `name`, even one that holds no lock (older code).

    Live as shm's one predicate says (writer_running): a killed writer whose pid another process
    now has is not one.
    """
    try:
        seg = shm.SegmentReader(name, writable=False)
    except (shm.SegmentError, OSError, ValueError):
        return None
    try:
        pid = seg.writer_pid
        alive = pid != os.getpid() and seg.writer_running()
    finally:
        seg.close()
    return Holder(pid=pid, role=CONTROL, cmdline=cmdline_of(pid), segment=name) if alive else None


def _claim_child(name: str, role: str, rig: str | None = None) -> Lock:
    """A segment's lock of `role` (control, recorder) for this process; UsageError (nothing taken) if refused.

    Refused when another process holds it, or when a supervisor other than this process's
    parent runs the segment (named first: stopping it is what frees the segment). The lock is
    taken before the supervisor's is looked at, so a supervisor claiming at the same moment
    sees this one.
    """
    prune()
    me = Holder(pid=os.getpid(), role=role, cmdline=own_cmdline(), segment=name, rig=rig or "")
    got = Lock.acquire(segment_lock_path(name, role), me)
    try:
        sup = holder_of(segment_lock_path(name, SUPERVISOR))
        if sup is not None and sup.pid != os.getppid():
            raise segment_busy(name, sup)
        if isinstance(got, Holder):
            raise segment_busy(name, got)
    except BaseException:
        if isinstance(got, Lock):
            got.release()
        raise
    return got


def claim_control(name: str, rig: str | None = None) -> list[Lock]:
    """What a control process holds for its lifetime: its segment and (on hardware) its rig.

    Refuses (UsageError, nothing taken) when a live control process writes the segment, when a
    supervisor other than this process's parent runs it, or when another control process drives
    the rig.
    """
    held = [_claim_child(name, CONTROL, rig)]
    try:
        writer = live_writer(name)
        if writer is not None:
            raise segment_busy(name, writer)
        if rig:
            got = Lock.acquire(rig_lock_path(rig), held[0].holder)
            if isinstance(got, Holder):
                raise rig_busy(rig, got)
            held.append(got)
    except BaseException:
        release_all(held)
        raise
    return held


def claim_recorder(name: str) -> Lock:
    """What a recorder holds for its lifetime: the recording of its segment (one recorder per segment).

    Refuses (UsageError, nothing taken) when another recorder records the segment, or when a
    supervisor other than this process's parent runs it (its own recorder records it).
    """
    return _claim_child(name, RECORDER)


def release_all(locks: list[Lock]) -> None:
    for lock in reversed(locks):
        lock.release()
    locks.clear()


def claim_supervisor(
    name: str, ports: dict[str, tuple[str, int]], rig: str | None = None, data_dir: str = ""
) -> list[Lock]:
    """What `softarm run`/`serve` holds for its lifetime: its segment and (with an API server, a
    SOFTARM_PORT in `ports`) its data directory, checked free with its ports and rig.

    `ports` maps each setting (SOFTARM_PORT, ...) to the (host, port) a child will listen on.
    Refuses (UsageError, nothing taken, nothing changed) when any of them is taken: a second
    server on one data directory would accept campaigns the first one's queue then runs.
    """
    prune()
    me = Holder(pid=os.getpid(), role=SUPERVISOR, cmdline=own_cmdline(), segment=name,
                ports={k: p for k, (_, p) in ports.items()}, rig=rig or "", data_dir=data_dir)  # fmt: skip
    got = Lock.acquire(segment_lock_path(name, SUPERVISOR), me)
    if isinstance(got, Holder):
        raise segment_busy(name, got)
    held = [got]
    try:
        children = (holder_of(segment_lock_path(name, role)) for role in (CONTROL, RECORDER))
        for h in (*children, live_writer(name)):
            if h is not None:
                raise segment_busy(name, h)
        if data_dir and "SOFTARM_PORT" in ports:
            data = Lock.acquire(data_lock_path(data_dir), me)
            if isinstance(data, Holder):
                raise data_busy(data_dir, data)
            held.append(data)
        for setting, (host, port) in ports.items():
            check_port_free(setting, host, port)
        if rig:
            h = holder_of(rig_lock_path(rig))
            if h is not None:
                raise rig_busy(rig, h)
    except BaseException:
        release_all(held)
        raise
    return held


# -- ports -------------------------------------------------------------------------------


def port_free(host: str, port: int) -> bool:
    """True if a server could listen on host:port now (as uvicorn and viser bind: SO_REUSEADDR).

    OSError (socket.gaierror included) if it could not for another reason: `host` does not
    resolve, or is not an address of this machine.
    """
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            if exc.errno in (errno.EADDRINUSE, errno.EACCES):
                return False
            raise
    return True


def _claimed(port: int) -> Holder | None:
    """A live softarm supervisor (not this process) whose children listen on `port`."""
    return next((h for h in live_holders(SUPERVISOR) if port in h.ports.values() and h.pid != os.getpid()), None)


def _listener(port: int) -> Holder | None:
    """Any process listening on `port` (as far as this user may see)."""
    try:
        import psutil

        for c in psutil.net_connections(kind="inet"):
            if c.status == psutil.CONN_LISTEN and c.laddr and c.laddr.port == port and c.pid:
                return Holder(pid=c.pid, role="process", cmdline=cmdline_of(c.pid))
    except (ImportError, OSError, RuntimeError):
        log.debug("cannot list the listening sockets", exc_info=True)
    return None


def check_host(setting: str, host: str) -> None:
    """Refuse (UsageError naming `setting`) a host this machine cannot listen on: unresolvable, or not its own."""
    try:
        port_free(host, 0)
    except OSError as exc:
        raise UsageError(f"{setting}: cannot listen on {host!r} ({exc.strerror or exc}); "
                         "allowed: an address or name of this machine, e.g. 127.0.0.1") from None  # fmt: skip


def check_port_free(setting: str, host: str, port: int) -> None:
    """Refuse (UsageError) if a process listens on host:port, or another softarm has claimed it."""
    claimed = _claimed(port)
    try:
        free = port_free(host, port)
    except OSError as exc:
        raise UsageError(f"{setting} {port}: cannot listen on {host}:{port} ({exc.strerror or exc})") from None
    if claimed is None and free:
        return
    h = claimed or _listener(port)
    who = f" by {h.describe()}" if h is not None else ""
    stop = f"stop it with `kill {h.pid}`, or " if h is not None else ""
    raise UsageError(f"{setting} {port}: {host}:{port} is in use{who}; {stop}set another {setting}")
