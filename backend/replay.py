"""The 3D view's replay of a recorded run: one transport (run, time, play/pause, speed) per rig.

viser draws one scene for every browser watching it, so what the 3D view shows is a fact of
the rig, like its lease: the panel that starts a replay moves the view of every panel, each
panel's transport follows the `replay` events, and the scene says REPLAY while it lasts. A
trip ends it (an operator must see the live joint in a fault), as does DELETE.

The state is kept as an anchor (t_s at a monotonic instant) and a rate, so nobody streams
times: the viewer and each panel run the same clock from the last event, and only a seek,
a pause or a change of speed is sent.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from pydantic import Field

from app.experiments.runfile import RUN_ID_PATTERN
from backend.schemas import InModel, OutModel

MAX_SPEED = 16.0
MIN_SPEED = 1.0 / 16.0


class ReplayRequest(InModel):
    """Show run `run_id` in the 3D view from `t_s`, playing or paused, at `speed` × real time."""

    run_id: str = Field(pattern=RUN_ID_PATTERN, description="The run to replay (one with signals).")
    t_s: float = Field(0.0, ge=0.0, le=1e7, description="Run time to show (clamped to the run's length).")
    playing: bool = Field(True, description="Advance the time at `speed`, or hold it.")
    speed: float = Field(1.0, ge=MIN_SPEED, le=MAX_SPEED, description="Replay rate over real time.")


class ReplayState(OutModel):
    """What the 3D view shows: live (active false) or a run at `t_s`, advancing at `speed` when playing."""

    active: bool = Field(description="A replay is shown (else the view is live).")
    run_id: str | None = None
    t_s: float = Field(0.0, description="Run time shown now.")
    duration_s: float = Field(0.0, description="The run's length.")
    playing: bool = False
    speed: float = 1.0
    version: int = Field(0, description="Increments on every change (seek, pause, speed, start, stop).")


@dataclass
class _Anchor:
    run_id: str
    duration_s: float
    t_s: float
    at_s: float  # time.monotonic() when t_s held
    playing: bool
    speed: float


class Replay:
    """The transport, thread-safe (sync routes run in a thread pool, the watcher on the loop).

    Each change is published (`on_change`, the `replay` event) under the transport's lock, so
    the events leave in the order of the changes and a follower never ends on an older one.
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic,
                 on_change: Callable[[ReplayState], None] | None = None) -> None:  # fmt: skip
        self._clock = clock
        self.on_change = on_change
        self._lock = threading.Lock()
        self._anchor: _Anchor | None = None
        self._version = 0

    def state(self) -> ReplayState:
        """The state now: a playing replay's time advanced from its anchor, held at the run's end."""
        with self._lock:
            return self._state()

    def _state(self) -> ReplayState:
        a, version = self._anchor, self._version
        if a is None:
            return ReplayState(active=False, version=version)
        t = a.t_s + (a.speed * (self._clock() - a.at_s) if a.playing else 0.0)
        at_end = t >= a.duration_s
        return ReplayState(
            active=True,
            run_id=a.run_id,
            t_s=round(min(t, a.duration_s), 6),
            duration_s=a.duration_s,
            playing=a.playing and not at_end,
            speed=a.speed,
            version=version,
        )

    def _changed(self) -> ReplayState:
        self._version += 1
        state = self._state()
        if self.on_change is not None:
            self.on_change(state)
        return state

    def set(self, req: ReplayRequest, duration_s: float) -> ReplayState:
        """Start, seek, pause/play or change speed (the whole transport in one request)."""
        with self._lock:
            t = min(req.t_s, duration_s)
            self._anchor = _Anchor(req.run_id, duration_s, t, self._clock(), req.playing, req.speed)
            return self._changed()

    def stop(self) -> bool:
        """Back to live; False if no replay was shown."""
        with self._lock:
            if self._anchor is None:
                return False
            self._anchor = None
            self._changed()
        return True
