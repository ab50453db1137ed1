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

The sections are one table, the class attributes of `_Segment`: the layout, the JSON header,
the numpy views (`seg.ring`, `writer.mailbox`...) and close() all read it, so a new section is
one line. Every word inside a row has an IntEnum (HeaderWord, MailWord, AckWord, RunWord) and
every status stored in one too (PlanStatus, RunKind, RunStatus, AckStatus); the JSON header
carries their names. Python on the tick path keeps enum lookups out of the tick (an attribute
lookup on an IntEnum costs as much as the numpy store it indexes).

Torn reads are impossible: a ring slot's sequence is set to BUSY before its sample is
written and to the sample's index after, and every numpy assignment below is a separate
C call, so the stores reach memory in program order (x86-64 keeps store order); readers
check the sequence before and after copying. The writer never waits on a reader.
"""

from __future__ import annotations

import enum
import fcntl
import json
import logging
import mmap
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar, overload

import numpy as np
import numpy.typing as npt

from app.channels import CHANNELS, N_CHANNELS

# The name rule lives in app.rt.naming (light: the CLI checks names while it parses); the
# segment's users name these through shm.
from app.rt.naming import DEFAULT_NAME, segment_path
from app.rt.naming import SHM_DIR as SHM_DIR

log = logging.getLogger(__name__)

MAGIC = b"SOFTARM\x00"
SCHEMA_VERSION = 6
"""2: the gains vector grew to 16 (the relay plan's d and ε); 3: runs carry their gains; 4: gains
vectors of 32 words (the adaptive law's estimator settings); 5: the samples carry the adaptive
law's estimate (two channels)."""
CAPACITY = 1 << 15  # 32768 samples: 16.4 s at 2 kHz
BUSY = -1.0


@enum.unique
class HeaderWord(enum.IntEnum):
    """Header words (int64, at the start of the header page; the JSON layout follows at LAYOUT_OFFSET)."""

    MAGIC = 0  # 8 bytes
    VERSION = 1
    PID = 2
    BOOT_NS = 3  # CLOCK_REALTIME ns when the writer created the segment
    HEARTBEAT = 4  # incremented every tick
    HEARTBEAT_NS = 5  # CLOCK_MONOTONIC ns of the last heartbeat
    ALIVE = 6  # 1 while the writer runs, 0 after a clean exit
    HEAD = 7  # index of the next ring sample (samples written so far)
    LAYOUT_LEN = 8
    CMD_TAIL = 9  # number of commands written (by clients, under the lock)
    RECORDER_NEXT = 10  # the oldest ring index the recorder still needs: an open run's next, else the head
    #                     it last looked at (a run it has yet to see starts there or later); −1: no recorder
    WRITER_START = 11  # the writer's start time (clock ticks after boot, /proc/<pid>/stat); 0: unknown
    RECORDER_PID = 12  # the recorder following this segment (0: none): a live one is waited for longer
    STOPPING = 13  # 1 once the writer is stopping: the runs it ends as aborted next are cut by its stop,
    #                not by an operator or a trip (a reader must not take them for an abort)


N_HEADER_WORDS = 16  # room to grow
LAYOUT_OFFSET = 256
HEADER_BYTES = 16384  # schema 3: room for the JSON layout of the sections and channels to come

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
    "plan_status",  # a PlanStatus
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
    "plan_run",  # the runs-table number of the running (or last) plan, 0 before the first
    "adapt_updates",  # the adaptive PI-MBPI's estimator updates (NaN under any other law; the
    # estimate itself is in every sample: channels adapt_A_ratio, adapt_friction_nm)
)
ST: dict[str, int] = {n: i for i, n in enumerate(STATE_FIELDS)}
N_STATE = 64  # room to grow


@enum.unique
class PlanStatus(enum.IntEnum):
    """The state record's plan_status: what became of the last plan."""

    IDLE = 0  # none has run yet
    RUNNING = 1
    COMPLETED = 2
    ABORTED = 3


# Statistics record (float64), under a seqlock: the loop's timings (written by its compiled code,
# app.rt.fastloop, by position in these groups), what the OS granted, the driver's link counters.
LOOP_STATS: tuple[str, ...] = (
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
)
# Start-up (the first app.rt.fastloop.STARTUP_TICKS) apart: LOOP_STATS are steady state's once
# `steady` is 1; start-up's worst is kept here.
STARTUP_STATS: tuple[str, ...] = (
    "steady",
    "startup_ticks",
    "startup_overruns",
    "startup_missed_outer",
    "startup_lateness_max_us",
    "startup_compute_max_us",
)
# Python's time between two ticks (commands, a plan's start and end), apart from the ticks' compute.
SERVICE_STATS: tuple[str, ...] = ("service_count", "service_p50_us", "service_p99_us", "service_max_us")
# The link's round trips (the testbed: command sent → the first sensor datagram acknowledging it,
# by the kernel's receive stamps), steady state's like LOOP_STATS; 0 without a link.
LINK_STATS: tuple[str, ...] = ("link_rtt_count", "link_rtt_p50_us", "link_rtt_p99_us", "link_rtt_p999_us",
                               "link_rtt_max_us")  # fmt: skip
HOST_STATS: tuple[str, ...] = (
    "rt_fifo",
    "rt_affinity",
    "rt_mlock",
    "driver_lost",
    "driver_late",
    "driver_dup",
    "driver_misses",
)
STATS_FIELDS: tuple[str, ...] = ("seq", *LOOP_STATS, *HOST_STATS, *STARTUP_STATS, *SERVICE_STATS, *LINK_STATS)
SS: dict[str, int] = {n: i for i, n in enumerate(STATS_FIELDS)}
N_STATS = 64


@enum.unique
class MailWord(enum.IntEnum):
    """A mailbox slot (float64): header words, then the payload."""

    SEQ = 0  # command number (1-based); written last
    KIND = 1  # an app.rt.commands.Cmd
    ARG0 = 2  # first scalar argument (up to N_MAILBOX_SCALARS of them)
    PAYLOAD = 10  # start of the vector payload


MAILBOX_SLOTS = 64
N_MAILBOX_SCALARS = MailWord.PAYLOAD - MailWord.ARG0
MAILBOX_WORDS = 512
MAILBOX_TEXT_BYTES = 4096  # JSON: a run's metadata, per slot


@enum.unique
class AckWord(enum.IntEnum):
    """One acknowledgement per mailbox slot (float64)."""

    SEQ = 0  # acknowledged command number
    STATUS = 1  # an AckStatus
    REASON = 2  # an app.rt.commands.Reason (the reasons table in the layout)
    T_S = 3  # loop time when handled
    WALL_NS = 4


ACK_WORDS = 8  # room to grow


@enum.unique
class AckStatus(enum.IntEnum):
    """What the loop answered."""

    APPLIED = 1
    REFUSED = 2


# Documents the loop publishes for readers (JSON text): seq and length, then the bytes.
DOC_PLANT = 0  # the driver's parameters (the simulator's plant)
DOC_MODEL = 1  # the controller-side model in force and the calibration profile it came from
DOC_TRIP = 2  # the latched trip in words (app/rt/trips.py): its fault, time and detail
N_DOCS = 3
DOC_BYTES = 8192

# Every preset's current gains (the loop keeps one vector per preset), and the active vector.
MAX_PRESETS = 16
N_GAIN_WORDS = 32  # ≥ N_GAINS; a longer gains vector changes the binary layout (a new SCHEMA_VERSION)

# The runs table: the last N_RUNS runs (plans and free recordings) with their ring span, so a
# recorder that polls slower than runs come and go still writes every one of them.
N_RUNS = 16


@enum.unique
class RunWord(enum.IntEnum):
    """A row of the runs table (float64)."""

    SEQ = 0  # run number (1-based), written last
    KIND = 1  # a RunKind
    START = 2  # ring index of the first sample
    END = 3  # ring index after the last sample (−1 while running)
    STATUS = 4  # a RunStatus
    DOC_LEN = 5  # bytes of the run's metadata JSON in runs_docs
    CONTROLLER = 6  # the preset the loop ran it with (an index into the layout's presets)


RUN_WORDS = 8  # room to grow


@enum.unique
class RunKind(enum.IntEnum):
    """What made a run."""

    PLAN = 1
    FREE = 2  # a free recording


@enum.unique
class RunStatus(enum.IntEnum):
    """Where a run is."""

    RUNNING = 1
    COMPLETED = 2
    ABORTED = 3


_RUN_STATUSES = frozenset(int(m) for m in RunStatus)

CODES: dict[str, type[enum.IntEnum]] = {
    "plan_status": PlanStatus,
    "run_kind": RunKind,
    "run_status": RunStatus,
    "ack_status": AckStatus,
}
"""The status codes stored in the segment, published by name in the layout JSON."""


def _align(n: int, to: int = 64) -> int:
    return (n + to - 1) // to * to


class Dim(enum.Enum):
    """A section dimension that is a property of the segment (its layout JSON says which)."""

    CAPACITY = "capacity"  # ring slots
    CHANNELS = "channels"  # sample channels


_D = TypeVar("_D", bound=np.generic)
Fields = tuple[str, ...] | type[enum.IntEnum] | None


class Section(Generic[_D]):
    """One section of the segment, declared as a class attribute of _Segment (its table).

    The declaration is everything: the layout allocates it (in declaration order), the JSON
    header describes it, every mapping makes a numpy view of it, and close() drops that view.
    On a mapped segment the attribute is the view itself (an instance attribute, as fast as
    any); this descriptor only answers once the segment is closed.
    """

    def __init__(
        self,
        dtype: type[_D],
        shape: tuple[int | Dim, ...],
        *,
        fields: Fields = None,
        note: str = "",
        key: str = "",
        offset: int | None = None,
    ) -> None:
        self.dtype = np.dtype(dtype).newbyteorder("<")
        self.shape = shape
        self.fields = fields
        self.note = note
        self._key = key
        self.offset = offset  # fixed (the header); None: placed by Layout.build
        self.name = ""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    @property
    def key(self) -> str:
        """The section's name in the JSON header (kept as existing readers know it)."""
        return self._key or self.name

    def resolve(self, capacity: int, n_channels: int) -> tuple[int, ...]:
        dims = {Dim.CAPACITY: capacity, Dim.CHANNELS: n_channels}
        return tuple(dims[d] if isinstance(d, Dim) else d for d in self.shape)

    def nbytes(self, capacity: int, n_channels: int) -> int:
        return int(np.prod(self.resolve(capacity, n_channels))) * self.dtype.itemsize

    def describe(self, offset: int, capacity: int, n_channels: int) -> dict[str, Any]:
        """The section's entry in the JSON header."""
        shape = self.resolve(capacity, n_channels)
        d: dict[str, Any] = {"offset": offset, "dtype": self.dtype.str, "shape": list(shape)}
        if len(shape) == 1:
            d["length"] = shape[0]
        if isinstance(self.fields, tuple):
            d["fields"] = list(self.fields)
        elif self.fields is not None:
            d["fields"] = {m.name.lower(): int(m) for m in self.fields}
        if self.note:
            d["rows"] = self.note
        return d

    @overload
    def __get__(self, obj: None, owner: type) -> Section[_D]: ...
    @overload
    def __get__(self, obj: object, owner: type) -> npt.NDArray[_D]: ...
    def __get__(self, obj: object | None, owner: type) -> Section[_D] | npt.NDArray[_D]:
        if obj is None:
            return self
        raise SegmentError(f"{self.name}: the segment is closed")


@dataclass(frozen=True)
class Layout:
    """Byte offsets of the sections (by name), the segment's size, ring capacity and channels."""

    offsets: dict[str, int]
    size: int
    capacity: int = CAPACITY
    channels: tuple[str, ...] = CHANNELS

    @classmethod
    def build(cls, capacity: int = CAPACITY) -> Layout:
        """Every placed section after the header, 64-byte aligned, in declaration order."""
        off = HEADER_BYTES
        offsets: dict[str, int] = {}
        for sec in _Segment.sections():
            if sec.offset is not None:
                continue
            offsets[sec.name] = off
            off = _align(off + sec.nbytes(capacity, N_CHANNELS))
        return cls(offsets, _align(off, 4096), capacity)

    def offset(self, sec: Section[Any]) -> int:
        return sec.offset if sec.offset is not None else self.offsets[sec.name]

    def to_json(self, extra: dict[str, Any]) -> bytes:
        n_ch = len(self.channels)
        d = {
            "schema_version": SCHEMA_VERSION,
            "sections": {s.key: s.describe(self.offset(s), self.capacity, n_ch) for s in _Segment.sections()},
            "channels": list(self.channels),
            "size": self.size,
            "codes": {name: {str(int(m)): m.name.lower() for m in codes} for name, codes in CODES.items()},
            **extra,
        }
        return json.dumps(d, separators=(",", ":"), allow_nan=False).encode()

    @classmethod
    def from_json(cls, raw: bytes) -> tuple[Layout, dict[str, Any]]:
        """The layout a segment's JSON header describes; SegmentError if it lacks a section this code maps."""
        d = json.loads(raw)
        s = d["sections"]
        capacity = int(s["ring_seq"]["length"])
        channels = tuple(d["channels"])
        offsets: dict[str, int] = {}
        for sec in _Segment.sections():
            if sec.offset is not None:
                continue
            entry = s.get(sec.key)
            if entry is None:
                raise SegmentError(f"section {sec.key}: missing from the segment's layout")
            expected = list(sec.resolve(capacity, len(channels)))
            if "shape" in entry and list(entry["shape"]) != expected:
                raise SegmentError(f"section {sec.key}: shape {entry['shape']}, this code reads {expected}")
            offsets[sec.name] = int(entry["offset"])
        return cls(offsets, int(d["size"]), capacity, channels), d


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


class _Segment:
    """A mapped segment file: a numpy view per section. The class attributes below are THE section table.

    Adding a section is one line here: the layout places it, the JSON header describes it, every
    mapping views it (as the attribute of that name) and close() drops the view. Its position
    in this table is its position in the file, so a new section goes last, with a new
    SCHEMA_VERSION (the binary layout changed).
    """

    header = Section(np.int64, (N_HEADER_WORDS,), fields=HeaderWord, offset=0)
    state = Section(np.float64, (N_STATE,), fields=STATE_FIELDS)
    stats = Section(np.float64, (N_STATS,), fields=STATS_FIELDS)
    ring_seq = Section(np.float64, (Dim.CAPACITY,))
    ring = Section(np.float64, (Dim.CAPACITY, Dim.CHANNELS), key="ring_data")
    mailbox = Section(np.float64, (MAILBOX_SLOTS, MAILBOX_WORDS), fields=MailWord)
    mailbox_text = Section(np.uint8, (MAILBOX_SLOTS, MAILBOX_TEXT_BYTES))
    acks = Section(np.float64, (MAILBOX_SLOTS, ACK_WORDS), fields=AckWord)
    docs_head = Section(np.float64, (N_DOCS, 2))
    docs = Section(np.uint8, (N_DOCS, DOC_BYTES))
    runs = Section(np.float64, (N_RUNS, RUN_WORDS), fields=RunWord)
    runs_docs = Section(np.uint8, (N_RUNS, DOC_BYTES))
    gains = Section(
        np.float64,
        (MAX_PRESETS + 2, N_GAIN_WORDS),
        note="row 0: seqlock word; row 1: the active gains; row 2 + i: preset i's gains",
    )
    runs_gains = Section(
        np.float64, (N_RUNS, N_GAIN_WORDS), note="per runs-table row: the gains vector the loop ran the run with"
    )

    @classmethod
    def sections(cls) -> list[Section[Any]]:
        """The table, in declaration (= file) order."""
        return [v for v in vars(_Segment).values() if isinstance(v, Section)]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        """A subclass attribute named like a section would hide its view (a property wins over it)."""
        super().__init_subclass__(**kwargs)
        clash = sorted({sec.name for sec in _Segment.sections()} & set(vars(cls)))
        if clash:
            raise TypeError(f"{cls.__name__}.{clash[0]}: the name of a segment section")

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
            shape = sec.resolve(lay.capacity, len(lay.channels))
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


def create_segment(name: str = DEFAULT_NAME, extra: dict[str, Any] | None = None, capacity: int = CAPACITY) -> Path:
    """Create the segment, replacing whatever is at its path.

    The caller holds the segment's control lock (app.rt.locks.claim_control, which refuses while
    another control process runs it): that lock, not the old file's words, says who may write,
    so a killed writer's leftover is replaced even when its pid now names another process.
    """
    path = segment_path(name)
    if path.exists():
        _log_replaced(path)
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
        old = _Segment(path, writable=False)
    except (SegmentError, OSError) as exc:
        log.warning("replacing unreadable segment %s: %s", path, exc)
        return
    pid, running = old.writer_pid, old.writer_running()
    old.close()
    log.warning("replacing %s segment %s (writer pid %d)", "a live" if running else "stale", path, pid)


class SegmentWriter(_Segment):
    """The control process's side: publishes samples, state and stats; reads commands."""

    def __init__(self, name: str = DEFAULT_NAME, extra: dict[str, Any] | None = None) -> None:
        self.name = name
        super().__init__(create_segment(name, extra), writable=True)
        self.capacity = self.layout.capacity
        from app.rt import ring  # compiled: only the writer loads numba

        self._ring = ring

    @property
    def head(self) -> int:
        """Samples published so far (the header's HEAD word, which the compiled loop advances)."""
        return int(self.header[HeaderWord.HEAD])

    def publish(self, sample: npt.NDArray[np.float64]) -> int:
        """Append one sample to the ring (BUSY, data, sequence, head: in this order)."""
        return int(self._ring.ring_publish(self.header, self.ring_seq, self.ring, sample))

    def beat(self, now_ns: int) -> None:
        """The heartbeat readers judge the writer's health by."""
        self.header[HeaderWord.HEARTBEAT] += 1
        self.header[HeaderWord.HEARTBEAT_NS] = now_ns

    def write_record(self, record: npt.NDArray[np.float64], values: npt.NDArray[np.float64]) -> None:
        """Seqlock write: odd sequence, values, even sequence."""
        self._ring.write_record(record, values)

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

    def begin_run(
        self,
        seq: int,
        kind: RunKind,
        start: int,
        doc: npt.NDArray[np.uint8],
        controller: int,
        gains: npt.NDArray[np.float64],
    ) -> None:
        """Enter a run in the runs table (metadata, controller and gains first, its number last).

        The gains are the loop's own vector at the run's start, so a run file records what ran
        (the preset as retuned live, the request's overrides, what the plan imposes).
        """
        slot = seq % N_RUNS
        row = self.runs[slot]
        row[RunWord.SEQ] = 0.0
        n = min(doc.size, DOC_BYTES)
        self.runs_docs[slot, :n] = doc[:n]
        row[RunWord.DOC_LEN] = n
        row[RunWord.CONTROLLER] = controller
        self.runs_gains[slot, : gains.size] = gains
        row[RunWord.KIND] = float(kind)
        row[RunWord.START] = start
        row[RunWord.END] = -1.0
        row[RunWord.STATUS] = float(RunStatus.RUNNING)
        row[RunWord.SEQ] = seq

    def end_run(self, seq: int, end: int, status: RunStatus) -> None:
        """Close a run's span (end index before status: a reader seeing the status sees the end)."""
        row = self.runs[seq % N_RUNS]
        if int(row[RunWord.SEQ]) == seq:
            row[RunWord.END] = end
            row[RunWord.STATUS] = float(status)

    def mark_stopping(self) -> None:
        """Say the writer is stopping (before it ends its open runs as aborted)."""
        self.header[HeaderWord.STOPPING] = 1

    def close(self, unlink: bool = True) -> None:
        """Mark the segment cleanly closed and (by default) remove it, and its mailbox's lock file:
        a clean stop leaves nothing in /dev/shm."""
        self.header[HeaderWord.ALIVE] = 0
        super().close()
        if unlink:
            self.path.unlink(missing_ok=True)
            MailboxLock.path_of(self.name).unlink(missing_ok=True)  # no segment, so no client to serialise


class SegmentReader(_Segment):
    """A reader's side: latest state, ring samples since the last read, stats, commands out.

    Readers map the file and never unlink it.
    """

    def __init__(self, name: str = DEFAULT_NAME, writable: bool = True) -> None:
        self.name = name
        path = segment_path(name)
        if not path.exists():
            raise SegmentError(f"{path}: no control process is publishing (segment missing)")
        super().__init__(path, writable=writable)
        self.channels = self.layout.channels
        self.capacity = self.layout.capacity
        self.boot_ns = int(self.header[HeaderWord.BOOT_NS])
        self.next_index = int(self.header[HeaderWord.HEAD])
        self.lost = 0
        self.writable = writable

    # -- health ---------------------------------------------------------------------------

    def heartbeat_age_s(self) -> float:
        """Seconds since the writer's last heartbeat (monotonic clock, same machine)."""
        last = int(self.header[HeaderWord.HEARTBEAT_NS])
        return (time.monotonic_ns() - last) / 1e9 if last else float("inf")

    def writer_alive(self, max_age_s: float = 0.5) -> bool:
        """The writer runs (writer_running) and beats: healthy enough to take commands."""
        return self.heartbeat_age_s() < max_age_s and self.writer_running()

    @property
    def stopping(self) -> bool:
        """The writer has begun to stop: what it aborts now, its stop cut (HeaderWord.STOPPING)."""
        return bool(self.header[HeaderWord.STOPPING])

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

    def model_doc(self) -> dict[str, Any]:
        """The controller-side model in force and its calibration ({"model", "calibration"}); a
        segment whose loop has not published it yet gives the header's model, no calibration."""
        _, text = self.read_doc(DOC_MODEL)
        doc = json.loads(text) if text else {}
        return {"model": doc.get("model", self.info.get("model", {})), "calibration": doc.get("calibration")}

    def read_doc(self, doc: int) -> tuple[int, str]:
        """A published document: (its sequence, the text); (0, "") before the first."""
        head = self.docs_head[doc]
        seq, raw = seqlock_read(head[:1], lambda: (int(head[0]), bytes(self.docs[doc, : int(head[1])])), "document")
        return seq // 2, raw.decode("utf-8", "replace")

    def read_gains(self) -> npt.NDArray[np.float64]:
        """A consistent copy of the gains section (row 1 active, row 2 + i preset i)."""
        return seqlock_read(self.gains[0, :1], self.gains.copy, "gains")

    def read_run(self, seq: int) -> dict[str, Any] | None:
        """Run number `seq` (1-based) from the runs table, or None if it is not (or no longer) there.

        kind and status come as the lower-case names of RunKind and RunStatus.
        """
        if seq < 1:
            return None  # an empty row reads as run 0
        slot = seq % N_RUNS
        row = self.runs[slot]
        if int(row[RunWord.SEQ]) != seq:
            return None
        n = int(row[RunWord.DOC_LEN])
        status = int(row[RunWord.STATUS])
        info = {
            "seq": seq,
            "kind": ("plan" if row[RunWord.KIND] == RunKind.PLAN else "free"),
            "start": int(row[RunWord.START]),
            "end": int(row[RunWord.END]),
            "status": RunStatus(status).name.lower() if status in _RUN_STATUSES else "running",
            "doc": bytes(self.runs_docs[slot, :n]).decode("utf-8", "replace"),
            "controller": int(row[RunWord.CONTROLLER]),
            "gains": self.runs_gains[slot].copy(),
        }
        return info if int(row[RunWord.SEQ]) == seq else None

    @property
    def head(self) -> int:
        return int(self.header[HeaderWord.HEAD])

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
        super().close()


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


def run_doc(info: Mapping[str, Any]) -> dict[str, Any]:
    """A runs-table row's command text (read_run's "doc") as the JSON object it was sent as; {} when
    the row has none or it is not one (the recorder keeps its own copy of a malformed text)."""
    try:
        doc = json.loads(info["doc"]) if info.get("doc") else {}
    except ValueError:
        return {}
    return doc if isinstance(doc, dict) else {}
