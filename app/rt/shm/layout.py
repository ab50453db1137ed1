"""The segment's layout: its words, fields, status codes and the section table (`Sections`), and
`Layout`, which places the sections and describes them in the JSON header readers parse.

Pure description: no mapping, no I/O; the compiled ring protocol (app.rt.shm.ring) and both ends
of the segment (writer, reader) read it.
"""

from __future__ import annotations

import enum
import json
from dataclasses import dataclass
from typing import Any, Generic, TypeVar, overload

import numpy as np
import numpy.typing as npt

from app.channels import CHANNELS, N_CHANNELS

MAGIC = b"SOFTARM\x00"
SCHEMA_VERSION = 7
"""2: the gains vector grew to 16 (the relay plan's d and ε); 3: runs carry their gains; 4: gains
vectors of 32 words (the adaptive law's estimator settings); 5: the samples carry the adaptive
law's estimate (two channels); 7: a rig's joints (the ring's row holds each joint's channels, the
state record each joint's fields, the gains section each joint's presets; the runs their joint)."""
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
HEADER_BYTES = 65536  # schema 7: room for the JSON layout and the rig's description (12 joints, every field)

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
    "plan_joint",  # the joint the running (or last) plan targets: its index in the rig
    "trip_joint",  # the joint whose fault latched the trip (−1: none); every joint is then tripped
)
ST: dict[str, int] = {n: i for i, n in enumerate(STATE_FIELDS)}
N_STATE = 64  # room to grow: the rig's fields; each joint's follow (JOINT_STATE_FIELDS)

JOINT_STATE_FIELDS: tuple[str, ...] = (
    "law",
    "controller",
    "fault",
    "fault_t_s",
    "reference_rad",
    "torque_ref_nm",
    "adapt_updates",
    "load_kg",
    "dp_max_kgcm2",
    "angle_limit_rad",
)
"""Each joint's fields in the state record: joint j's at N_STATE + j·N_JOINT_STATE (the rig's fields
above are joint 0's where they name one: a one-joint reader reads as before)."""
JST: dict[str, int] = {n: i for i, n in enumerate(JOINT_STATE_FIELDS)}
N_JOINT_STATE = 16  # room to grow


def joint_state_at(joint: int, field: str) -> int:
    """Where joint `joint`'s `field` sits in the state record."""
    return N_STATE + joint * N_JOINT_STATE + JST[field]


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
    JOINT = 9  # the joint the command addresses: its index in the rig (NaN: the first)
    PAYLOAD = 10  # start of the vector payload


MAILBOX_SLOTS = 64
N_MAILBOX_SCALARS = MailWord.JOINT - MailWord.ARG0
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

# Every preset's current gains (the loop keeps one vector per preset per joint), and the active
# vector: row 0 the seqlock word, then per joint a block of GAIN_BLOCK rows (active, then presets).
MAX_PRESETS = 16
GAIN_BLOCK = MAX_PRESETS + 1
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
    JOINT = 7  # the joint its plan targets (an index into the layout's joints; 0 for a free recording)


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


RUN_STATUSES = frozenset(int(m) for m in RunStatus)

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
    COLUMNS = "columns"  # a ring row's words: every joint's channels, joint after joint
    STATE = "state"  # the state record's words: the rig's, then each joint's
    GAIN_ROWS = "gain_rows"  # the seqlock row, then each joint's block of gains


def dims(capacity: int, n_joints: int) -> dict[Dim, int]:
    """Every dimension's size in a segment of this ring and rig."""
    return {
        Dim.CAPACITY: capacity,
        Dim.COLUMNS: n_joints * N_CHANNELS,
        Dim.STATE: N_STATE + n_joints * N_JOINT_STATE,
        Dim.GAIN_ROWS: 1 + n_joints * GAIN_BLOCK,
    }


_D = TypeVar("_D", bound=np.generic)
Fields = tuple[str, ...] | type[enum.IntEnum] | None


class Section(Generic[_D]):
    """One section of the segment, declared as a class attribute of Sections (the table).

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

    def resolve(self, sizes: dict[Dim, int]) -> tuple[int, ...]:
        return tuple(sizes[d] if isinstance(d, Dim) else d for d in self.shape)

    def nbytes(self, sizes: dict[Dim, int]) -> int:
        return int(np.prod(self.resolve(sizes))) * self.dtype.itemsize

    def describe(self, offset: int, sizes: dict[Dim, int]) -> dict[str, Any]:
        """The section's entry in the JSON header."""
        shape = self.resolve(sizes)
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


class Sections:
    """THE section table: its class attributes. Adding a section is one line here: the layout places
    it, the JSON header describes it, every mapping (app.rt.shm.segment.Segment) views it as the
    attribute of that name and close() drops the view. Its position in this table is its position
    in the file, so a new section goes last, with a new SCHEMA_VERSION (the binary layout changed).
    """

    header = Section(np.int64, (N_HEADER_WORDS,), fields=HeaderWord, offset=0)
    state = Section(np.float64, (Dim.STATE,), fields=STATE_FIELDS, note="then each joint's JOINT_STATE_FIELDS")
    stats = Section(np.float64, (N_STATS,), fields=STATS_FIELDS)
    ring_seq = Section(np.float64, (Dim.CAPACITY,))
    ring = Section(np.float64, (Dim.CAPACITY, Dim.COLUMNS), key="ring_data")
    mailbox = Section(np.float64, (MAILBOX_SLOTS, MAILBOX_WORDS), fields=MailWord)
    mailbox_text = Section(np.uint8, (MAILBOX_SLOTS, MAILBOX_TEXT_BYTES))
    acks = Section(np.float64, (MAILBOX_SLOTS, ACK_WORDS), fields=AckWord)
    docs_head = Section(np.float64, (N_DOCS, 2))
    docs = Section(np.uint8, (N_DOCS, DOC_BYTES))
    runs = Section(np.float64, (N_RUNS, RUN_WORDS), fields=RunWord)
    runs_docs = Section(np.uint8, (N_RUNS, DOC_BYTES))
    gains = Section(
        np.float64,
        (Dim.GAIN_ROWS, N_GAIN_WORDS),
        note="row 0: seqlock word; joint j's block from row 1 + j·17: its active gains, then preset i's",
    )
    runs_gains = Section(
        np.float64, (N_RUNS, N_GAIN_WORDS), note="per runs-table row: the gains vector its joint ran the run with"
    )

    @classmethod
    def sections(cls) -> list[Section[Any]]:
        """The table, in declaration (= file) order."""
        return [v for v in vars(Sections).values() if isinstance(v, Section)]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        """A subclass attribute named like a section would hide its view (a property wins over it)."""
        super().__init_subclass__(**kwargs)
        clash = sorted({sec.name for sec in Sections.sections()} & set(vars(cls)))
        if clash:
            raise TypeError(f"{cls.__name__}.{clash[0]}: the name of a segment section")


@dataclass(frozen=True)
class Layout:
    """Byte offsets of the sections (by name), the segment's size, ring capacity and channels."""

    offsets: dict[str, int]
    size: int
    capacity: int = CAPACITY
    channels: tuple[str, ...] = CHANNELS
    joints: tuple[str, ...] = ("",)
    """The rig's joints in order (one unnamed joint: the testbed of old)."""

    @classmethod
    def build(cls, capacity: int = CAPACITY, joints: tuple[str, ...] = ("",)) -> Layout:
        """Every placed section after the header, 64-byte aligned, in declaration order."""
        sizes = dims(capacity, len(joints))
        off = HEADER_BYTES
        offsets: dict[str, int] = {}
        for sec in Sections.sections():
            if sec.offset is not None:
                continue
            offsets[sec.name] = off
            off = _align(off + sec.nbytes(sizes))
        return cls(offsets, _align(off, 4096), capacity, CHANNELS, joints)

    @property
    def sizes(self) -> dict[Dim, int]:
        return dims(self.capacity, len(self.joints))

    def offset(self, sec: Section[Any]) -> int:
        return sec.offset if sec.offset is not None else self.offsets[sec.name]

    def to_json(self, extra: dict[str, Any]) -> bytes:
        sizes = self.sizes
        d = {
            "schema_version": SCHEMA_VERSION,
            "sections": {s.key: s.describe(self.offset(s), sizes) for s in Sections.sections()},
            "channels": list(self.channels),
            "joints": list(self.joints),
            "joint_state_fields": list(JOINT_STATE_FIELDS),
            "joint_state": {"offset": N_STATE, "words": N_JOINT_STATE},
            "gain_block": GAIN_BLOCK,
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
        joints = tuple(d["joints"])
        if channels != CHANNELS or not joints:
            raise SegmentError(f"channels: {len(channels)} per joint and {len(joints)} joints, this code reads "
                               f"{N_CHANNELS} per joint for one joint or more")  # fmt: skip
        sizes = dims(capacity, len(joints))
        offsets: dict[str, int] = {}
        for sec in Sections.sections():
            if sec.offset is not None:
                continue
            entry = s.get(sec.key)
            if entry is None:
                raise SegmentError(f"section {sec.key}: missing from the segment's layout")
            expected = list(sec.resolve(sizes))
            if "shape" in entry and list(entry["shape"]) != expected:
                raise SegmentError(f"section {sec.key}: shape {entry['shape']}, this code reads {expected}")
            offsets[sec.name] = int(entry["offset"])
        return cls(offsets, int(d["size"]), capacity, channels, joints), d


def ring_columns(joints: tuple[str, ...]) -> tuple[str, ...]:
    """A ring row's names: one joint's channels as they are, a rig's each under its joint
    (`<joint>.<channel>`: a joint's name has no dot)."""
    if len(joints) == 1:
        return CHANNELS
    return tuple(f"{j}.{c}" for j in joints for c in CHANNELS)


class SegmentError(RuntimeError):
    """The segment is missing, foreign, of another schema, or its writer is gone."""
