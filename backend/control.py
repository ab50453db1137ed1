"""The server's link to the control process: a ControlClient that reconnects, and 503 when down.

The server only reads shared memory and writes commands; it never runs a control law. A
refused command becomes the HTTP error that fits its reason (409 for a conflict, 422 for an
invalid value).
"""

from __future__ import annotations

import threading

from app.control.gains import PRESETS
from app.control.laws import gains_from_vector
from app.rt import shm
from app.rt.client import Ack, ControlClient
from backend.refusals import ConflictError, InvalidError, UnavailableError

CONFLICT_REASONS = ("tripped", "plan is running", "no plan is running", "only on the simulator", "no torque loop",
                    "runs on the model")  # fmt: skip


class ControlDownError(UnavailableError):
    """No live control process (no segment, or no heartbeat)."""

    def __init__(self, detail: str) -> None:
        super().__init__(f"control process unavailable: {detail}")


class ControlLink:
    """One ControlClient shared by the server's requests, reattached when the process restarts."""

    def __init__(self, segment: str, max_heartbeat_age_s: float = 1.0) -> None:
        self.segment = segment
        self.max_age_s = max_heartbeat_age_s
        self._client: ControlClient | None = None
        self._lock = threading.Lock()

    def peek(self) -> ControlClient | None:
        """The client if the segment exists (alive or not), for health and telemetry."""
        with self._lock:
            try:
                if self._client is None or self._client.seg.replaced():
                    if self._client is not None:
                        self._client.close()
                    self._client = ControlClient(self.segment)
            except shm.SegmentError:
                self._client = None
            return self._client

    def get(self) -> ControlClient:
        """The client of a live control process, or 503."""
        client = self.peek()
        if client is None:
            raise ControlDownError(f"no segment /dev/shm/{self.segment}")
        if not client.seg.writer_alive(self.max_age_s):
            raise ControlDownError(f"no heartbeat for {client.seg.heartbeat_age_s():.1f} s")
        return client

    def close(self) -> None:
        with self._lock:
            if self._client is not None:
                self._client.close()
                self._client = None


def raise_for(ack: Ack, field: str | None = None) -> Ack:
    """A refused command as ConflictError (409) or InvalidError (422, naming the field)."""
    if ack.applied:
        return ack
    if any(r in ack.reason for r in CONFLICT_REASONS):
        raise ConflictError(ack.reason)
    raise InvalidError(f"{field}: {ack.reason}" if field else ack.reason)


def all_gains(
    client: ControlClient, joint: int = 0
) -> tuple[dict[str, float | str], dict[str, dict[str, float | str]]]:
    """A joint's (active gains, every preset's gains) from the segment (the first joint's by default)."""
    g = client.seg.read_gains(joint)
    presets = client.presets
    active_name = presets[active_preset(client, joint)]
    every = {name: gains_from_vector(PRESETS[name].law, g[2 + i]) for i, name in enumerate(presets) if name in PRESETS}
    return gains_from_vector(PRESETS[active_name].law, g[1]), every


def active_preset(client: ControlClient, joint: int = 0) -> int:
    """The preset a joint's controller runs (its index in the layout's presets)."""
    return int(client.state()["controller"] if joint == 0 else client.joint_states()[joint]["controller"])


def joint_law(client: ControlClient, joint: int = 0) -> int:
    """The law a joint's controller runs now (app.control.layout.Law)."""
    return int(client.state()["law"] if joint == 0 else client.joint_states()[joint]["law"])
