"""The shared-memory segment between the control process (one writer) and its readers.

A file in /dev/shm mapped by every process (not multiprocessing.shared_memory, whose
resource tracker unlinks a segment when any attached reader exits). Layout, all
little-endian and 64-byte aligned, described in a JSON header so readers need no code
changes when it grows:

    header   magic, schema version, writer pid and boot time, heartbeat, head index
    state    seqlock record: the loop's status (mode, fault, plan, command acks)
    stats    seqlock record: timing statistics
    ring     CAPACITY slots of (sequence, sample): the last ~16 s of 2 kHz samples
    mailbox  command slots written by clients (under a file lock), read by the loop
    acks     one acknowledgement per mailbox slot

Torn reads are impossible: a ring slot's sequence is set to BUSY before its sample is
written and to the sample's index after, and every numpy assignment below is a separate
C call, so the stores reach memory in program order (x86-64 keeps store order); readers
check the sequence before and after copying. The writer never waits on a reader.
"""

from __future__ import annotations

import fcntl
import json
import logging
import mmap
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from app.channels import CHANNELS, N_CHANNELS

log = logging.getLogger(__name__)

MAGIC = b"SOFTARM\x00"
SCHEMA_VERSION = 2  # 2: the gains vector grew to 16 (the relay plan's d and ε)
SHM_DIR = Path("/dev/shm")
DEFAULT_NAME = "softarm"
CAPACITY = 1 << 15  # 32768 samples: 16.4 s at 2 kHz
BUSY = -1.0

# Header words (int64 view over the first 4 KiB).
H_MAGIC = 0  # 8 bytes
H_VERSION = 1
H_PID = 2
H_BOOT_NS = 3  # CLOCK_REALTIME ns when the writer created the segment
H_HEARTBEAT = 4  # incremented every tick
H_HEARTBEAT_NS = 5  # CLOCK_MONOTONIC ns of the last heartbeat
H_ALIVE = 6  # 1 while the writer runs, 0 after a clean exit
H_HEAD = 7  # index of the next ring sample (samples written so far)
H_LAYOUT_LEN = 8
H_CMD_TAIL = 9  # number of commands written (by clients, under the lock)
H_RECORDER_NEXT = 10  # the recorder's next ring index while it has runs open (−1: none)
N_HEADER_WORDS = 16
LAYOUT_OFFSET = 256
HEADER_BYTES = 4096

# State record (float64), under a seqlock (word 0: odd while being written).
STATE_FIELDS: tuple[str, ...] = (
    "seq",
    "t_s",
    "law",
    "controller",  # index into the preset list published in the layout
    "fault",
    "fault_t_s",
    "reference_rad",
    "torque_ref_nm",
    "plan_active",
    "plan_t_s",
    "plan_duration_s",
    "plan_seq",  # increments when a plan starts
    "plan_status",  # 0 idle, 1 running, 2 completed, 3 aborted
    "plan_start_index",  # ring index of the plan's first sample
    "plan_end_index",
    "recording",
    "record_seq",
    "record_start_index",
    "record_end_index",
    "run_seq",  # runs (plans and free recordings) entered in the runs table so far
    "load_kg",
    "cmd_done",  # commands processed so far
    "speed",  # simulated seconds per wall second (0: as fast as possible)
    "simulated",
    "dp_max_kgcm2",
    "angle_limit_rad",
)
ST: dict[str, int] = {n: i for i, n in enumerate(STATE_FIELDS)}
N_STATE = 64  # room to grow

STATS_FIELDS: tuple[str, ...] = (
    "seq",
    "ticks",
    "overruns",
    "missed_outer",
    "lateness_p50_us",
    "lateness_p99_us",
    "lateness_p999_us",
    "lateness_max_us",
    "compute_p50_us",
    "compute_p99_us",
    "compute_p999_us",
    "compute_max_us",
    "period_p50_us",
    "period_p99_us",
    "period_p999_us",
    "period_max_us",
    "publish_p50_us",
    "publish_p99_us",
    "publish_max_us",
    "rate_hz",
    "rt_fifo",
    "rt_affinity",
    "rt_mlock",
    "driver_lost",
    "driver_late",
    "driver_dup",
    "driver_misses",
)
SS: dict[str, int] = {n: i for i, n in enumerate(STATS_FIELDS)}
N_STATS = 64

# Mailbox slots (float64): header words then payload.
MAILBOX_SLOTS = 64
M_SEQ = 0  # command number (1-based); written last
M_KIND = 1
M_ARG0 = 2  # first scalar argument
N_MAILBOX_SCALARS = 8
M_PAYLOAD = M_ARG0 + N_MAILBOX_SCALARS  # start of the vector payload
MAILBOX_WORDS = 512
MAILBOX_TEXT_BYTES = 4096  # JSON: a run's metadata, per slot

# Documents the loop publishes for readers (JSON text): seq and length, then the bytes.
DOC_PLANT = 0  # the driver's parameters (the simulator's plant)
N_DOCS = 2
DOC_BYTES = 8192

# Every preset's current gains (the loop keeps one vector per preset), and the active vector.
MAX_PRESETS = 16
N_GAIN_WORDS = 16  # ≥ N_GAINS, room to grow

# The runs table: the last N_RUNS runs (plans and free recordings) with their ring span, so a
# recorder that polls slower than runs come and go still writes every one of them.
N_RUNS = 16
RUN_WORDS = 8
R_SEQ = 0  # run number (1-based), written last
R_KIND = 1  # RUN_PLAN or RUN_FREE
R_START = 2  # ring index of the first sample
R_END = 3  # ring index after the last sample (−1 while running)
R_STATUS = 4  # RUN_RUNNING, RUN_COMPLETED, RUN_ABORTED
R_DOC_LEN = 5  # bytes of the run's metadata JSON in runs_docs
RUN_PLAN, RUN_FREE = 1.0, 2.0
RUN_RUNNING, RUN_COMPLETED, RUN_ABORTED = 1.0, 2.0, 3.0

A_SEQ = 0  # acknowledged command number
A_STATUS = 1  # 1 applied, 2 refused
A_REASON = 2  # index into the reasons table in the layout
A_T_S = 3  # loop time when handled
A_WALL_NS = 4
ACK_WORDS = 8


def _align(n: int, to: int = 64) -> int:
    return (n + to - 1) // to * to


@dataclass(frozen=True)
class Layout:
    """Byte offsets of the sections; written as JSON into the header."""

    state: int
    stats: int
    ring_seq: int
    ring_data: int
    mailbox: int
    mailbox_text: int
    acks: int
    docs_head: int
    docs: int
    runs: int
    runs_docs: int
    gains: int
    size: int
    capacity: int = CAPACITY
    channels: tuple[str, ...] = CHANNELS

    @classmethod
    def build(cls, capacity: int = CAPACITY) -> Layout:
        off = HEADER_BYTES
        state = off
        off = _align(off + N_STATE * 8)
        stats = off
        off = _align(off + N_STATS * 8)
        ring_seq = off
        off = _align(off + capacity * 8)
        ring_data = off
        off = _align(off + capacity * N_CHANNELS * 8)
        mailbox = off
        off = _align(off + MAILBOX_SLOTS * MAILBOX_WORDS * 8)
        mailbox_text = off
        off = _align(off + MAILBOX_SLOTS * MAILBOX_TEXT_BYTES)
        acks = off
        off = _align(off + MAILBOX_SLOTS * ACK_WORDS * 8)
        docs_head = off
        off = _align(off + N_DOCS * 2 * 8)
        docs = off
        off = _align(off + N_DOCS * DOC_BYTES)
        runs = off
        off = _align(off + N_RUNS * RUN_WORDS * 8)
        runs_docs = off
        off = _align(off + N_RUNS * DOC_BYTES)
        gains = off
        off = _align(off + (MAX_PRESETS + 2) * N_GAIN_WORDS * 8)
        return cls(
            state, stats, ring_seq, ring_data, mailbox, mailbox_text, acks, docs_head, docs, runs, runs_docs, gains,
            _align(off, 4096), capacity,
        )  # fmt: skip

    def to_json(self, extra: dict[str, Any]) -> bytes:
        d = {
            "schema_version": SCHEMA_VERSION,
            "sections": {
                "state": {"offset": self.state, "fields": list(STATE_FIELDS), "dtype": "<f8"},
                "stats": {"offset": self.stats, "fields": list(STATS_FIELDS), "dtype": "<f8"},
                "ring_seq": {"offset": self.ring_seq, "length": self.capacity, "dtype": "<f8"},
                "ring_data": {"offset": self.ring_data, "shape": [self.capacity, len(self.channels)], "dtype": "<f8"},
                "mailbox": {"offset": self.mailbox, "shape": [MAILBOX_SLOTS, MAILBOX_WORDS], "dtype": "<f8"},
                "mailbox_text": {"offset": self.mailbox_text, "shape": [MAILBOX_SLOTS, MAILBOX_TEXT_BYTES]},
                "acks": {"offset": self.acks, "shape": [MAILBOX_SLOTS, ACK_WORDS], "dtype": "<f8"},
                "docs_head": {"offset": self.docs_head, "shape": [N_DOCS, 2], "dtype": "<f8"},
                "docs": {"offset": self.docs, "shape": [N_DOCS, DOC_BYTES]},
                "runs": {"offset": self.runs, "shape": [N_RUNS, RUN_WORDS], "dtype": "<f8"},
                "runs_docs": {"offset": self.runs_docs, "shape": [N_RUNS, DOC_BYTES]},
                "gains": {
                    "offset": self.gains,
                    "shape": [MAX_PRESETS + 2, N_GAIN_WORDS],
                    "dtype": "<f8",
                    "rows": "row 0: seqlock word; row 1: the active gains; row 2 + i: preset i's gains",
                },
            },
            "channels": list(self.channels),
            "size": self.size,
            **extra,
        }
        return json.dumps(d).encode()

    @classmethod
    def from_json(cls, raw: bytes) -> tuple[Layout, dict[str, Any]]:
        d = json.loads(raw)
        s = d["sections"]
        layout = cls(
            state=s["state"]["offset"],
            stats=s["stats"]["offset"],
            ring_seq=s["ring_seq"]["offset"],
            ring_data=s["ring_data"]["offset"],
            mailbox=s["mailbox"]["offset"],
            mailbox_text=s["mailbox_text"]["offset"],
            acks=s["acks"]["offset"],
            docs_head=s["docs_head"]["offset"],
            docs=s["docs"]["offset"],
            runs=s["runs"]["offset"],
            runs_docs=s["runs_docs"]["offset"],
            gains=s["gains"]["offset"],
            size=d["size"],
            capacity=s["ring_seq"]["length"],
            channels=tuple(d["channels"]),
        )
        return layout, d


class SegmentError(RuntimeError):
    """The segment is missing, foreign, of another schema, or its writer is gone."""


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


def segment_path(name: str = DEFAULT_NAME) -> Path:
    """Where the segment's file lives (/dev/shm/<name>)."""
    if "/" in name or not name:
        raise ValueError(f"name: a plain file name is required (got {name!r})")
    return SHM_DIR / name


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class _Mapped:
    """Numpy views over a mapped segment file."""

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
        self.header = np.frombuffer(buf, dtype="<i8", count=N_HEADER_WORDS, offset=0)
        if bytes(buf[:8]) != MAGIC:
            raise SegmentError(f"{path}: not a softarm segment (bad magic)")
        version = int(self.header[H_VERSION])
        if version != SCHEMA_VERSION:
            raise SegmentError(f"{path}: schema version {version}, this code reads {SCHEMA_VERSION}")
        raw = bytes(buf[LAYOUT_OFFSET : LAYOUT_OFFSET + int(self.header[H_LAYOUT_LEN])])
        self.layout, self.info = Layout.from_json(raw)
        lay = self.layout
        n_ch = len(lay.channels)
        self.state = np.frombuffer(buf, dtype="<f8", count=N_STATE, offset=lay.state)
        self.stats = np.frombuffer(buf, dtype="<f8", count=N_STATS, offset=lay.stats)
        self.ring_seq = np.frombuffer(buf, dtype="<f8", count=lay.capacity, offset=lay.ring_seq)
        self.ring = np.frombuffer(buf, dtype="<f8", count=lay.capacity * n_ch, offset=lay.ring_data).reshape(
            lay.capacity, n_ch
        )
        self.mailbox = np.frombuffer(buf, dtype="<f8", count=MAILBOX_SLOTS * MAILBOX_WORDS, offset=lay.mailbox).reshape(
            MAILBOX_SLOTS, MAILBOX_WORDS
        )
        self.mailbox_text = np.frombuffer(
            buf, dtype=np.uint8, count=MAILBOX_SLOTS * MAILBOX_TEXT_BYTES, offset=lay.mailbox_text
        ).reshape(MAILBOX_SLOTS, MAILBOX_TEXT_BYTES)
        self.acks = np.frombuffer(buf, dtype="<f8", count=MAILBOX_SLOTS * ACK_WORDS, offset=lay.acks).reshape(
            MAILBOX_SLOTS, ACK_WORDS
        )
        self.docs_head = np.frombuffer(buf, dtype="<f8", count=N_DOCS * 2, offset=lay.docs_head).reshape(N_DOCS, 2)
        self.docs = np.frombuffer(buf, dtype=np.uint8, count=N_DOCS * DOC_BYTES, offset=lay.docs).reshape(
            N_DOCS, DOC_BYTES
        )
        self.runs = np.frombuffer(buf, dtype="<f8", count=N_RUNS * RUN_WORDS, offset=lay.runs).reshape(
            N_RUNS, RUN_WORDS
        )
        self.runs_docs = np.frombuffer(buf, dtype=np.uint8, count=N_RUNS * DOC_BYTES, offset=lay.runs_docs).reshape(
            N_RUNS, DOC_BYTES
        )
        self.gains = np.frombuffer(buf, dtype="<f8", count=(MAX_PRESETS + 2) * N_GAIN_WORDS, offset=lay.gains).reshape(
            MAX_PRESETS + 2, N_GAIN_WORDS
        )

    def close(self) -> None:
        """Drop the views and the mapping (never unlinks the file)."""
        for attr in ("header", "state", "stats", "ring_seq", "ring", "mailbox", "mailbox_text", "acks", "docs_head",
                     "docs", "runs", "runs_docs", "gains"):  # fmt: skip
            self.__dict__.pop(attr, None)
        try:
            self._mm.close()
        except BufferError:
            log.debug("segment views still referenced; mapping closes when they go")


def create_segment(name: str = DEFAULT_NAME, extra: dict[str, Any] | None = None, capacity: int = CAPACITY) -> Path:
    """Create (or replace a stale) segment; refuses while another live writer owns it."""
    path = segment_path(name)
    if path.exists():
        try:
            old = _Mapped(path, writable=False)
            pid, alive = int(old.header[H_PID]), int(old.header[H_ALIVE])
            old.close()
            if alive and _pid_alive(pid) and pid != os.getpid():
                raise SegmentError(f"{path}: in use by a live control process (pid {pid})")
            log.warning("replacing stale segment %s (writer pid %d is gone)", path, pid)
        except SegmentError as exc:
            if "in use" in str(exc):
                raise
            log.warning("replacing unreadable segment %s: %s", path, exc)
        path.unlink(missing_ok=True)
    layout = Layout.build(capacity)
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
            header[H_VERSION] = SCHEMA_VERSION
            header[H_PID] = os.getpid()
            header[H_BOOT_NS] = time.time_ns()
            header[H_LAYOUT_LEN] = len(blob)
            header[H_ALIVE] = 1
            header[H_RECORDER_NEXT] = -1
            seq = np.frombuffer(mm, dtype="<f8", count=capacity, offset=layout.ring_seq)
            seq[:] = BUSY
            del header, seq
            mm[:8] = MAGIC  # last: a reader never sees a half-made segment
    finally:
        os.close(fd)
    os.replace(tmp, path)
    return path


class SegmentWriter:
    """The control process's side: publishes samples, state and stats; reads commands."""

    def __init__(self, name: str = DEFAULT_NAME, extra: dict[str, Any] | None = None) -> None:
        self.name = name
        self.path = create_segment(name, extra)
        self._m = _Mapped(self.path, writable=True)
        m = self._m
        self.header, self.state, self.stats = m.header, m.state, m.stats
        self.ring_seq, self.ring = m.ring_seq, m.ring
        self.mailbox, self.mailbox_text, self.acks = m.mailbox, m.mailbox_text, m.acks
        self.docs_head, self.docs = m.docs_head, m.docs
        self.runs, self.runs_docs = m.runs, m.runs_docs
        self.gains = m.gains
        self.capacity = m.layout.capacity
        self._mask = self.capacity - 1
        self.head = 0

    def publish(self, sample: npt.NDArray[np.float64]) -> int:
        """Append one sample to the ring (BUSY, data, sequence, head: in this order)."""
        i = self.head
        j = i & self._mask
        self.ring_seq[j] = BUSY
        self.ring[j] = sample
        self.ring_seq[j] = i
        self.head = i + 1
        self.header[H_HEAD] = i + 1
        return i

    def beat(self, now_ns: int) -> None:
        """The heartbeat readers judge the writer's health by."""
        self.header[H_HEARTBEAT] += 1
        self.header[H_HEARTBEAT_NS] = now_ns

    def write_record(self, record: npt.NDArray[np.float64], values: npt.NDArray[np.float64]) -> None:
        """Seqlock write: odd sequence, values, even sequence."""
        s = record[0]
        record[0] = s + 1.0
        record[1 : values.size] = values[1:]
        record[0] = s + 2.0

    def write_doc(self, doc: int, data: bytes | npt.NDArray[np.uint8]) -> None:
        """Publish a document (seqlock: odd sequence while the bytes change)."""
        n = min(len(data), DOC_BYTES)
        head = self.docs_head[doc]
        s = head[0]
        head[0] = s + 1.0
        if isinstance(data, bytes):
            self.docs[doc, :n] = np.frombuffer(data[:n], dtype=np.uint8)
        else:
            self.docs[doc, :n] = data[:n]
        head[1] = n
        head[0] = s + 2.0

    def write_gains(self, active: npt.NDArray[np.float64], presets: list[npt.NDArray[np.float64]]) -> None:
        """Publish the active gains and every preset's (seqlock on row 0)."""
        g = self.gains
        s = g[0, 0]
        g[0, 0] = s + 1.0
        g[1, : active.size] = active
        for i, v in enumerate(presets[:MAX_PRESETS]):
            g[2 + i, : v.size] = v
        g[0, 0] = s + 2.0

    def begin_run(self, seq: int, kind: float, start: int, doc: npt.NDArray[np.uint8]) -> None:
        """Enter a run in the runs table (metadata first, its number last)."""
        slot = seq % N_RUNS
        row = self.runs[slot]
        row[R_SEQ] = 0.0
        n = min(doc.size, DOC_BYTES)
        self.runs_docs[slot, :n] = doc[:n]
        row[R_DOC_LEN] = n
        row[R_KIND] = kind
        row[R_START] = start
        row[R_END] = -1.0
        row[R_STATUS] = RUN_RUNNING
        row[R_SEQ] = seq

    def end_run(self, seq: int, end: int, status: float) -> None:
        """Close a run's span (end index before status: a reader seeing the status sees the end)."""
        row = self.runs[seq % N_RUNS]
        if int(row[R_SEQ]) == seq:
            row[R_END] = end
            row[R_STATUS] = status

    def close(self, unlink: bool = True) -> None:
        """Mark the segment cleanly closed and (by default) remove it."""
        self.header[H_ALIVE] = 0
        self._m.close()
        if unlink:
            self.path.unlink(missing_ok=True)


class SegmentReader:
    """A reader's side: latest state, ring samples since the last read, stats, commands out.

    Readers map the file and never unlink it.
    """

    def __init__(self, name: str = DEFAULT_NAME, writable: bool = True) -> None:
        self.name = name
        self.path = segment_path(name)
        if not self.path.exists():
            raise SegmentError(f"{self.path}: no control process is publishing (segment missing)")
        self._m = _Mapped(self.path, writable=writable)
        m = self._m
        self.layout, self.info = m.layout, m.info
        self.channels = m.layout.channels
        self.header, self.state, self.stats, self.ring_seq, self.ring = m.header, m.state, m.stats, m.ring_seq, m.ring
        self.mailbox, self.mailbox_text, self.acks = m.mailbox, m.mailbox_text, m.acks
        self.docs_head, self.docs = m.docs_head, m.docs
        self.runs, self.runs_docs = m.runs, m.runs_docs
        self.gains = m.gains
        self.capacity = m.layout.capacity
        self.boot_ns = int(self.header[H_BOOT_NS])
        self.inode = self._m.inode
        self.next_index = int(self.header[H_HEAD])
        self.lost = 0
        self.writable = writable

    # -- health ---------------------------------------------------------------------------

    @property
    def writer_pid(self) -> int:
        return int(self.header[H_PID])

    def heartbeat_age_s(self) -> float:
        """Seconds since the writer's last heartbeat (monotonic clock, same machine)."""
        last = int(self.header[H_HEARTBEAT_NS])
        return (time.monotonic_ns() - last) / 1e9 if last else float("inf")

    def writer_alive(self, max_age_s: float = 0.5) -> bool:
        return bool(self.header[H_ALIVE]) and self.heartbeat_age_s() < max_age_s and _pid_alive(self.writer_pid)

    def replaced(self) -> bool:
        """True when the path now holds another segment (the control process restarted).

        A new segment is always a new file (written aside, then renamed into place), so
        comparing inodes is enough: one stat, no mapping.
        """
        try:
            return os.stat(self.path).st_ino != self.inode
        except FileNotFoundError:
            return True

    # -- records ---------------------------------------------------------------------------

    def read_state(self) -> dict[str, float]:
        rec = seqlock_read(self.state[:1], self.state.copy, "state")
        return {name: float(rec[i]) for i, name in enumerate(STATE_FIELDS)}

    def read_stats(self) -> dict[str, float]:
        rec = seqlock_read(self.stats[:1], self.stats.copy, "stats")
        return {name: float(rec[i]) for i, name in enumerate(STATS_FIELDS)}

    def read_doc(self, doc: int) -> tuple[int, str]:
        """A published document: (its sequence, the text); (0, "") before the first."""
        head = self.docs_head[doc]
        seq, raw = seqlock_read(head[:1], lambda: (int(head[0]), bytes(self.docs[doc, : int(head[1])])), "document")
        return seq // 2, raw.decode("utf-8", "replace")

    def read_gains(self) -> npt.NDArray[np.float64]:
        """A consistent copy of the gains section (row 1 active, row 2 + i preset i)."""
        return seqlock_read(self.gains[0, :1], self.gains.copy, "gains")

    def read_run(self, seq: int) -> dict[str, Any] | None:
        """Run number `seq` from the runs table, or None if it is not (or no longer) there."""
        slot = seq % N_RUNS
        row = self.runs[slot]
        if int(row[R_SEQ]) != seq:
            return None
        n = int(row[R_DOC_LEN])
        info = {
            "seq": seq,
            "kind": "plan" if row[R_KIND] == RUN_PLAN else "free",
            "start": int(row[R_START]),
            "end": int(row[R_END]),
            "status": {RUN_RUNNING: "running", RUN_COMPLETED: "completed", RUN_ABORTED: "aborted"}.get(
                float(row[R_STATUS]), "running"
            ),
            "doc": bytes(self.runs_docs[slot, :n]).decode("utf-8", "replace"),
        }
        return info if int(row[R_SEQ]) == seq else None

    @property
    def head(self) -> int:
        return int(self.header[H_HEAD])

    def latest(self) -> npt.NDArray[np.float64] | None:
        """The newest consistent sample, or None before the first."""
        for _ in range(100):
            h = self.head
            if h == 0:
                return None
            i = h - 1
            j = i % self.capacity
            if self.ring_seq[j] != i:
                continue
            row = self.ring[j].copy()
            if self.ring_seq[j] == i:
                return row
        return None

    def read_new(self, max_samples: int | None = None) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64], int]:
        """Samples written since the last call: (rows, their ring indices, lost count).

        A reader that fell more than the ring behind skips to the oldest sample still in
        it and counts the ones it missed; a sample overwritten while being copied counts
        as lost too. Only consistent rows are returned, in order; `lost` also accumulates.
        """
        h = self.head
        start = self.next_index
        lost = 0
        oldest = h - self.capacity + 1  # one slot of slack: the writer may be filling the next one
        if start < oldest:
            lost += oldest - start
            start = oldest
        if max_samples is not None and h - start > max_samples:
            start = h - max_samples
        if h <= start:
            self.next_index = max(self.next_index, h)
            self.lost += lost
            return np.empty((0, len(self.channels))), np.empty(0, dtype=np.int64), lost
        idx = np.arange(start, h, dtype=np.int64)
        slots = idx % self.capacity
        seq_before = self.ring_seq[slots]
        rows = self.ring[slots]
        seq_after = self.ring_seq[slots]
        ok = (seq_before == idx) & (seq_after == idx)
        bad = int(idx.size - np.count_nonzero(ok))
        lost += bad
        self.lost += lost
        self.next_index = h
        if bad:
            return rows[ok], idx[ok], lost
        return rows, idx, lost

    def close(self) -> None:
        """Unmap; the segment stays for the writer and the other readers."""
        self._m.close()


def follow(reader: SegmentReader | None, name: str, writable: bool = False) -> SegmentReader | None:
    """The reader of segment `name` now: the same while it is current, a new one once the
    control process has restarted (the old one unmapped), None while there is none."""
    if reader is not None and not reader.replaced():
        return reader
    if reader is not None:
        reader.close()
    try:
        return SegmentReader(name, writable=writable)
    except SegmentError:
        return None


class MailboxLock:
    """Serialises command writers (clients) with an flock on a lock file; the loop never takes it."""

    def __init__(self, name: str) -> None:
        self._path = segment_path(name).with_name(f".{name}.lock")

    def __enter__(self) -> MailboxLock:
        self._fd = os.open(self._path, os.O_CREAT | os.O_RDWR, 0o660)
        fcntl.flock(self._fd, fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc: object) -> None:
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
