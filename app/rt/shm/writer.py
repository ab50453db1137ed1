"""The control process's end of the segment: it creates it and publishes samples, records,
documents, gains and runs (one writer; it never waits on a reader)."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from app.rt.naming import DEFAULT_NAME
from app.rt.shm import ring
from app.rt.shm.layout import DOC_BYTES, GAIN_BLOCK, MAX_PRESETS, N_RUNS, HeaderWord, RunKind, RunStatus, RunWord
from app.rt.shm.segment import MailboxLock, Segment, create_segment


class SegmentWriter(Segment):
    """The control process's side: publishes samples, state and stats; reads commands."""

    def __init__(self, name: str = DEFAULT_NAME, extra: dict[str, Any] | None = None,
                 joints: tuple[str, ...] = ("",)) -> None:  # fmt: skip
        self.name = name
        super().__init__(create_segment(name, extra, joints=joints), writable=True)
        self.capacity = self.layout.capacity

    @property
    def head(self) -> int:
        """Samples published so far (the header's HEAD word, which the compiled loop advances)."""
        return int(self.header[HeaderWord.HEAD])

    def publish(self, sample: npt.NDArray[np.float64]) -> int:
        """Append one sample to the ring (BUSY, data, sequence, head: in this order)."""
        return int(ring.ring_publish(self.header, self.ring_seq, self.ring, sample))

    def beat(self, now_ns: int) -> None:
        """The heartbeat readers judge the writer's health by."""
        self.header[HeaderWord.HEARTBEAT] += 1
        self.header[HeaderWord.HEARTBEAT_NS] = now_ns

    def write_record(self, record: npt.NDArray[np.float64], values: npt.NDArray[np.float64]) -> None:
        """Seqlock write: odd sequence, values, even sequence."""
        ring.write_record(record, values)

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

    def write_gains(
        self, active: npt.NDArray[np.float64], presets: list[npt.NDArray[np.float64]], joint: int = 0
    ) -> None:
        """Publish a joint's active gains and every preset's (seqlock on row 0)."""
        g = self.gains
        at = 1 + joint * GAIN_BLOCK
        s = g[0, 0]
        g[0, 0] = s + 1.0
        g[at, : active.size] = active
        for i, v in enumerate(presets[:MAX_PRESETS]):
            g[at + 1 + i, : v.size] = v
        g[0, 0] = s + 2.0

    def begin_run(
        self,
        seq: int,
        kind: RunKind,
        start: int,
        doc: npt.NDArray[np.uint8],
        controller: int,
        gains: npt.NDArray[np.float64],
        joint: int = 0,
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
        row[RunWord.JOINT] = joint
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
