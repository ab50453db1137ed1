"""A reader's end of the segment: health, the state and stats records, documents, gains, runs and
the ring's samples since its last read. Readers map the file and never unlink it; they load no
compiled code."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from app.rt.naming import DEFAULT_NAME, segment_path
from app.rt.shm.layout import (
    DOC_MODEL,
    GAIN_BLOCK,
    JOINT_STATE_FIELDS,
    N_JOINT_STATE,
    N_RUNS,
    N_STATE,
    RUN_STATUSES,
    STATE_FIELDS,
    STATS_FIELDS,
    HeaderWord,
    RunKind,
    RunStatus,
    RunWord,
    SegmentError,
    ring_columns,
)
from app.rt.shm.segment import Segment, seqlock_read


class SegmentReader(Segment):
    """A reader's side: latest state, ring samples since the last read, stats, commands out.

    Readers map the file and never unlink it.
    """

    def __init__(self, name: str = DEFAULT_NAME, writable: bool = True) -> None:
        self.name = name
        path = segment_path(name)
        if not path.exists():
            raise SegmentError(f"{path}: no control process is publishing (segment missing)")
        super().__init__(path, writable=writable)
        self.channels = self.layout.channels  # one joint's sample
        self.joints = self.layout.joints  # the rig's joints: a ring row is each one's channels in turn
        self.columns = ring_columns(self.joints)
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
        """The rig's state fields (those naming a joint's are joint 0's)."""
        rec = seqlock_read(self.state[:1], self.state.copy, "state")
        return {name: float(rec[i]) for i, name in enumerate(STATE_FIELDS)}

    def read_joint_states(self) -> list[dict[str, float]]:
        """Each joint's state fields (JOINT_STATE_FIELDS), in the rig's order, from one consistent copy."""
        rec = seqlock_read(self.state[:1], self.state.copy, "state")
        return [{name: float(rec[N_STATE + j * N_JOINT_STATE + i]) for i, name in enumerate(JOINT_STATE_FIELDS)}
                for j in range(len(self.joints))]  # fmt: skip

    def joint_index(self, name: str | None) -> int:
        """A joint's index by its name (None: the first); SegmentError naming the rig's joints."""
        if name is None:
            return 0
        if name in self.joints:
            return self.joints.index(name)
        raise SegmentError(f"joint: no joint {name!r} here; the rig's joints: {', '.join(self.joints)}")

    def joint_row(self, row: npt.NDArray[np.float64], joint: int = 0) -> npt.NDArray[np.float64]:
        """One joint's channels of a ring row (or of rows: the last axis)."""
        n = len(self.channels)
        return row[..., joint * n : (joint + 1) * n]

    def read_stats(self) -> dict[str, float]:
        rec = seqlock_read(self.stats[:1], self.stats.copy, "stats")
        return {name: float(rec[i]) for i, name in enumerate(STATS_FIELDS)}

    def model_doc(self, joint: int = 0) -> dict[str, Any]:
        """A joint's controller-side model in force and its calibration ({"model", "calibration"});
        a segment whose loop has not published it yet gives the header's model, no calibration."""
        _, text = self.read_doc(DOC_MODEL)
        doc = json.loads(text) if text else {}
        joints = doc.get("joints")
        if joint > 0 and isinstance(joints, list) and joint < len(joints):
            doc = joints[joint]
        return {"model": doc.get("model", self.info.get("model", {})), "calibration": doc.get("calibration")}

    def read_doc(self, doc: int) -> tuple[int, str]:
        """A published document: (its sequence, the text); (0, "") before the first."""
        head = self.docs_head[doc]
        seq, raw = seqlock_read(head[:1], lambda: (int(head[0]), bytes(self.docs[doc, : int(head[1])])), "document")
        return seq // 2, raw.decode("utf-8", "replace")

    def read_gains(self, joint: int = 0) -> npt.NDArray[np.float64]:
        """A consistent copy of a joint's gains (row 1 active, row 2 + i preset i; row 0 the seqlock's)."""
        g = seqlock_read(self.gains[0, :1], self.gains.copy, "gains")
        at = 1 + joint * GAIN_BLOCK
        return np.concatenate([g[:1], g[at : at + GAIN_BLOCK]])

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
            "status": RunStatus(status).name.lower() if status in RUN_STATUSES else "running",
            "doc": bytes(self.runs_docs[slot, :n]).decode("utf-8", "replace"),
            "controller": int(row[RunWord.CONTROLLER]),
            "joint": int(row[RunWord.JOINT]),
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
            return np.empty((0, len(self.columns))), np.empty(0, dtype=np.int64), lost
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


def run_doc(info: Mapping[str, Any]) -> dict[str, Any]:
    """A runs-table row's command text (read_run's "doc") as the JSON object it was sent as; {} when
    the row has none or it is not one (the recorder keeps its own copy of a malformed text)."""
    try:
        doc = json.loads(info["doc"]) if info.get("doc") else {}
    except ValueError:
        return {}
    return doc if isinstance(doc, dict) else {}
