"""A mapped segment file (`Segment`: a numpy view per section), its creation, the seqlock read and
the liveness of its writer; the mailbox's lock that serialises command writers."""

from __future__ import annotations

import fcntl
import logging
import mmap
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from app.rt.naming import DEFAULT_NAME as DEFAULT_NAME
from app.rt.naming import SHM_DIR as SHM_DIR
from app.rt.naming import segment_path as segment_path
from app.rt.shm.layout import (
    BUSY,
    CAPACITY,
    HEADER_BYTES,
    LAYOUT_OFFSET,
    MAGIC,
    N_HEADER_WORDS,
    SCHEMA_VERSION,
    HeaderWord,
    Layout,
    Sections,
    SegmentError,
)

log = logging.getLogger(__name__)

_T = TypeVar("_T")


def seqlock_read(seq: npt.NDArray[np.float64], read: Callable[[], _T], what: str, timeout_s: float = 0.2) -> _T:
    """Read under a seqlock: `read()` again until the sequence word seq[0] was even and unchanged.

    The writer makes the word odd while it writes; it may be descheduled there, so readers
    retry for up to timeout_s (yielding the CPU) before they give up loudly.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        s1 = seq[0]
        if s1 % 2.0 == 0.0:
            value = read()
            if seq[0] == s1:
                return value
        if time.monotonic() > deadline:
            raise SegmentError(f"{what} kept changing while being read (writer stuck mid-write?)")
        time.sleep(0)


def process_start_ticks(pid: int) -> int | None:
    """When process `pid` started, in clock ticks after boot; 0 if there is no such process, None if unreadable.

    With the pid it names one process for good: a pid is reused, a (pid, start) pair is not.
    """
    try:
        raw = Path(f"/proc/{pid}/stat").read_bytes()
    except (FileNotFoundError, ProcessLookupError):
        return 0
    except OSError:
        return None
    try:
        return int(raw[raw.rindex(b")") + 2 :].split()[19])  # field 22, counted after the command's ')'
    except (ValueError, IndexError):
        return None


def pid_alive(pid: int) -> bool:
    """Whether a process with this pid exists (one we may not signal counts as alive)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class Segment(Sections):
    """A mapped segment file: a numpy view per section of the table (layout.Sections)."""

    def __init__(self, path: Path, writable: bool) -> None:
        self.path = path
        fd = os.open(path, os.O_RDWR if writable else os.O_RDONLY)
        try:
            st = os.fstat(fd)
            self.inode = st.st_ino
            size = st.st_size
            if size < HEADER_BYTES:
                raise SegmentError(f"{path}: too small to be a softarm segment ({size} bytes)")
            prot = mmap.PROT_READ | (mmap.PROT_WRITE if writable else 0)
            self._mm = mmap.mmap(fd, size, mmap.MAP_SHARED, prot)
        finally:
            os.close(fd)
        buf = self._mm
        header = np.frombuffer(buf, dtype="<i8", count=N_HEADER_WORDS, offset=0)
        try:
            if bytes(buf[:8]) != MAGIC:
                raise SegmentError(f"{path}: not a softarm segment (bad magic)")
            version = int(header[HeaderWord.VERSION])
            if version != SCHEMA_VERSION:
                raise SegmentError(f"{path}: schema version {version}, this code reads {SCHEMA_VERSION}")
            raw = bytes(buf[LAYOUT_OFFSET : LAYOUT_OFFSET + int(header[HeaderWord.LAYOUT_LEN])])
            try:
                self.layout, self.info = Layout.from_json(raw)
            except SegmentError as exc:
                raise SegmentError(f"{path}: {exc}") from None
            if self.layout.size > size:
                raise SegmentError(f"{path}: {size} bytes, its layout needs {self.layout.size}")
        except BaseException:
            del header
            self._mm.close()
            raise
        del header
        lay = self.layout
        for sec in self.sections():
            shape = sec.resolve(lay.sizes)
            view = np.frombuffer(buf, dtype=sec.dtype, count=int(np.prod(shape)), offset=lay.offset(sec))
            vars(self)[sec.name] = view.reshape(shape)  # shadows the class's Section: a plain attribute

    @property
    def writer_pid(self) -> int:
        return int(self.header[HeaderWord.PID])

    def writer_running(self) -> bool:
        """THE test of whether this segment's writer still runs: it has not closed the segment,
        and its pid still names the process that created it (a killed writer's pid may be
        another process's by now; their start times tell them apart). No heartbeat: a writer
        that is merely slow (loaded machine, stopped in a debugger) still runs.
        """
        h = self.header
        if not h[HeaderWord.ALIVE]:
            return False
        pid, start = self.writer_pid, int(h[HeaderWord.WRITER_START])
        now = process_start_ticks(pid) if start else None
        return pid_alive(pid) if now is None else now == start

    def close(self) -> None:
        """Drop the views and the mapping (never unlinks the file)."""
        for sec in self.sections():
            vars(self).pop(sec.name, None)
        try:
            self._mm.close()
        except BufferError:
            log.debug("segment views still referenced; mapping closes when they go")


def create_segment(
    name: str = DEFAULT_NAME,
    extra: dict[str, Any] | None = None,
    capacity: int = CAPACITY,
    joints: tuple[str, ...] = ("",),
) -> Path:
    """Create the segment of a rig of these joints, replacing whatever is at its path.

    The caller holds the segment's control lock (app.rt.locks.claim_control, which refuses while
    another control process runs it): that lock, not the old file's words, says who may write,
    so a killed writer's leftover is replaced even when its pid now names another process.
    """
    path = segment_path(name)
    if path.exists():
        _log_replaced(path)
    layout = Layout.build(capacity, joints)
    blob = layout.to_json(extra or {})
    if LAYOUT_OFFSET + len(blob) > HEADER_BYTES:
        raise SegmentError("layout description does not fit the header")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_RDWR, 0o660)
    try:
        os.ftruncate(fd, layout.size)
        with mmap.mmap(fd, layout.size, mmap.MAP_SHARED, mmap.PROT_READ | mmap.PROT_WRITE) as mm:
            mm[LAYOUT_OFFSET : LAYOUT_OFFSET + len(blob)] = blob
            header = np.frombuffer(mm, dtype="<i8", count=N_HEADER_WORDS)
            header[HeaderWord.VERSION] = SCHEMA_VERSION
            header[HeaderWord.PID] = os.getpid()
            header[HeaderWord.WRITER_START] = process_start_ticks(os.getpid()) or 0
            header[HeaderWord.BOOT_NS] = time.time_ns()
            header[HeaderWord.LAYOUT_LEN] = len(blob)
            header[HeaderWord.ALIVE] = 1
            header[HeaderWord.RECORDER_NEXT] = -1
            seq = np.frombuffer(mm, dtype="<f8", count=capacity, offset=layout.offsets["ring_seq"])
            seq[:] = BUSY
            del header, seq
            mm[:8] = MAGIC  # last: a reader never sees a half-made segment
    finally:
        os.close(fd)
    os.replace(tmp, path)  # atomic: a reader maps the old segment or the new one, never none
    return path


def _log_replaced(path: Path) -> None:
    try:
        old = Segment(path, writable=False)
    except (SegmentError, OSError) as exc:
        log.warning("replacing unreadable segment %s: %s", path, exc)
        return
    pid, running = old.writer_pid, old.writer_running()
    old.close()
    log.warning("replacing %s segment %s (writer pid %d)", "a live" if running else "stale", path, pid)


class MailboxLock:
    """Serialises command writers (clients) with an flock on a lock file; the loop never takes it.

    The file (/dev/shm/.<name>.lock) goes with its segment: the writer's clean close removes it
    (the supervisor, for a writer that was killed). Each entry opens it afresh, so a client of a
    restarted segment locks the new file.
    """

    def __init__(self, name: str) -> None:
        self._path = self.path_of(name)

    @staticmethod
    def path_of(name: str) -> Path:
        """The lock file of segment `name`'s mailbox."""
        return segment_path(name).with_name(f".{name}.lock")

    def __enter__(self) -> MailboxLock:
        self._fd = os.open(self._path, os.O_CREAT | os.O_RDWR, 0o660)
        fcntl.flock(self._fd, fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc: object) -> None:
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
