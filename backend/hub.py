"""The telemetry hub: one reader of the ring for every WebSocket client.

A single task reads new samples from shared memory (500 Hz) and appends them to each
client's buffer; each client's sender takes what has accumulated at its own rate. A slow
client's buffer is bounded: it loses its oldest samples (and is told how many), and
never delays the others or the control loop, which never waits on any reader.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from app.channels import CHANNELS
from app.rt import shm

log = logging.getLogger(__name__)


@dataclass(eq=False)  # hashed by identity: one per client
class Subscriber:
    """One client's pending samples."""

    max_rows: int
    chunks: list[tuple[npt.NDArray[np.float64], int]] = field(default_factory=list)  # (rows, first index)
    rows: int = 0
    lost: int = 0
    wake: asyncio.Event = field(default_factory=asyncio.Event)

    def push(self, rows: npt.NDArray[np.float64], first: int, lost: int) -> None:
        self.chunks.append((rows, first))
        self.rows += rows.shape[0]
        self.lost += lost
        while self.rows > self.max_rows and len(self.chunks) > 1:
            old, _ = self.chunks.pop(0)
            self.rows -= old.shape[0]
            self.lost += old.shape[0]
        self.wake.set()

    def take(self) -> tuple[npt.NDArray[np.float64] | None, int, int]:
        """Everything since the last take: (rows, first index, samples lost meanwhile)."""
        if not self.chunks:
            return None, 0, 0
        first = self.chunks[0][1]
        rows = np.concatenate([c for c, _ in self.chunks]) if len(self.chunks) > 1 else self.chunks[0][0]
        lost = self.lost
        self.chunks, self.rows, self.lost = [], 0, 0
        self.wake.clear()
        return rows, first, lost


class TelemetryHub:
    """Reads the segment's ring and fans the samples out to subscribers."""

    def __init__(self, segment: str, poll_hz: float = 500.0) -> None:
        self.segment = segment
        self.period_s = 1.0 / poll_hz
        self.subscribers: set[Subscriber] = set()
        self.channels: tuple[str, ...] = ()  # a ring row's names (a rig's: each joint's, `<joint>.<channel>`)
        self.joints: tuple[str, ...] = ("",)
        self.seg: shm.SegmentReader | None = None

    def subscribe(self, max_rows: int = 4000) -> Subscriber:
        """A new client's buffer; its first frame starts from the newest sample."""
        with contextlib.suppress(shm.SegmentError):
            self._attach()
        sub = Subscriber(max_rows)
        self.subscribers.add(sub)
        return sub

    def channel_names(self) -> tuple[str, ...]:
        """The names of a ring row's columns (the run files' channels before a segment is seen)."""
        return self.channels or CHANNELS

    def joint_columns(self, joint: str | None) -> tuple[tuple[str, ...], slice]:
        """A joint's channel names and its columns in a row (None: every column, as they are named);
        ValueError naming `joint` and the rig's joints for a joint it lacks."""
        if joint is None:
            return self.channel_names(), slice(None)
        if joint not in self.joints:
            raise ValueError(f"joint: no joint {joint!r} here; the rig's joints: {', '.join(self.joints)}")
        j, n = self.joints.index(joint), len(CHANNELS)
        return CHANNELS, slice(j * n, (j + 1) * n)

    def unsubscribe(self, sub: Subscriber) -> None:
        self.subscribers.discard(sub)

    def _attach(self) -> bool:
        seg = shm.follow(self.seg, self.segment)
        if seg is not None and seg is not self.seg:
            self.channels, self.joints = seg.columns, seg.joints
        self.seg = seg
        return seg is not None

    async def run(self) -> None:
        while True:
            await asyncio.sleep(self.period_s)
            with contextlib.suppress(shm.SegmentError, ValueError):
                if not self.subscribers or not self._attach():
                    if self.seg is not None and not self.subscribers:
                        self.seg.next_index = self.seg.head  # nobody listens: skip ahead
                    continue
                assert self.seg is not None
                rows, idx, lost = self.seg.read_new()
                if idx.size or lost:
                    for sub in list(self.subscribers):
                        sub.push(rows, int(idx[0]) if idx.size else self.seg.next_index, lost)
