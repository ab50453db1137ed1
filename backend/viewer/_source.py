"""Following the control process's segment: attach, notice when its writer dies, reattach.

The view polls this at its frame rate. It never writes to the segment (the e-stop goes
through the API server or a ControlClient of its own) and never blocks on the writer.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from app.rt import shm
from backend.viewer._geometry import TestbedGeometry

log = logging.getLogger(__name__)

Status = Literal["live", "down", "replay"]


@dataclass(frozen=True)
class JointFrame:
    """A rig's joint after the first, for one frame: its name, newest sample, state (the rig's with
    its own load and reference) and geometry (from its own plant)."""

    name: str
    sample: dict[str, float] | None
    state: dict[str, float] | None
    geometry: TestbedGeometry


@dataclass(frozen=True)
class Snapshot:
    """What the view shows for one frame.

    Attributes:
        status: "live" while a writer publishes, "replay" for a recorded run's frame, else "down".
        message: why it is down (or which driver is live), for the operator.
        sample: the newest sample, channel name → value (None when down or before the first).
        state: the loop's state record (None when down).
        info: the segment's published extras (presets, laws, faults, ...).
        geometry: the testbed drawn, from the segment's plant document.
        generation: counts the (re)attaches to a control process (1 for the first).
        recorded: a replay's (run_id, controller).
        name: the first joint's name (a rig's; "" for the one-joint testbed).
        others: a rig's other joints, in its order.
    """

    status: Status
    message: str
    sample: dict[str, float] | None = None
    state: dict[str, float] | None = None
    info: Mapping[str, Any] = field(default_factory=dict)
    geometry: TestbedGeometry = field(default_factory=TestbedGeometry.from_params)
    generation: int = 0
    recorded: tuple[str, str] | None = None
    name: str = ""
    others: tuple[JointFrame, ...] = ()


class SegmentSource:
    """Reads segment `name` for the view; survives the control process stopping and restarting.

    A writer that stops beating (killed, stopped, crashed) shows as down; the old mapping is
    kept until a new control process replaces the file (`SegmentReader.replaced()`) or the
    file goes, then it reattaches. Attempts are spaced by retry_s.
    """

    def __init__(self, name: str = shm.DEFAULT_NAME, retry_s: float = 0.25, max_age_s: float = 0.5) -> None:
        self.name = name
        self.retry_s = retry_s
        self.max_age_s = max_age_s
        self.reader: shm.SegmentReader | None = None
        self.generation = 0
        self.geometry = TestbedGeometry.from_params()
        self.joint_geometries: tuple[TestbedGeometry, ...] = ()  # a rig's joints after the first
        self._info: Mapping[str, Any] = {}
        self._next_try_s = 0.0
        self._was_live = False
        self._why = f"no control process publishing /dev/shm/{name}"

    def _attach(self) -> str | None:
        """Open the segment; None on success, else why not."""
        try:
            reader = shm.SegmentReader(self.name, writable=False)
        except (shm.SegmentError, OSError, ValueError) as exc:
            return str(exc)
        self.reader = reader
        self.generation += 1
        self._info = dict(reader.info)
        self.geometry, *others = self._plant_geometries(reader)
        self.joint_geometries = tuple(others)
        log.info("attached to %s (writer pid %d, driver %s)", reader.path, reader.writer_pid, self._info.get("driver"))
        return None

    @staticmethod
    def _plant_geometries(reader: shm.SegmentReader) -> list[TestbedGeometry]:
        """Each joint's drawn testbed from the drivers' published parameters (defaults if none)."""
        try:
            _, text = reader.read_doc(shm.DOC_PLANT)
            doc = json.loads(text) if text else {}
            docs = doc.get("joints") or [doc]
            params = [d.get("params", {}) for d in docs]
        except (shm.SegmentError, ValueError, AttributeError):
            params = []
        params += [{}] * (len(reader.joints) - len(params))
        return [TestbedGeometry.from_plant_doc(p) if p else TestbedGeometry.from_params() for p in params]

    def _detach(self) -> None:
        if self.reader is not None:
            self.reader.close()
            self.reader = None

    def _down(self, message: str) -> Snapshot:
        if self._was_live:
            log.warning("%s", message)
            self._was_live = False
        return Snapshot("down", message, info=self._info, geometry=self.geometry, generation=self.generation)

    def poll(self) -> Snapshot:
        """The newest sample and state, or why there is none."""
        now = time.monotonic()
        if self.reader is None:
            if now < self._next_try_s:
                return self._down(self._why)
            self._next_try_s = now + self.retry_s
            why = self._attach()
            if why is not None:
                if why != self._why:
                    log.info("waiting for the control process: %s", why)
                    self._why = why
                return self._down(why)
        reader = self.reader
        assert reader is not None
        if not reader.writer_alive(self.max_age_s):
            if now >= self._next_try_s:
                self._next_try_s = now + self.retry_s
                try:
                    gone = reader.replaced()
                except (shm.SegmentError, OSError):
                    gone = True
                if gone:
                    log.info("segment %s was replaced or removed; reattaching", reader.path)
                    self._detach()
                    self._next_try_s = 0.0
                    return self._down(f"control process restarting (/dev/shm/{self.name})")
            return self._down(f"control process down (writer pid {reader.writer_pid} not beating)")
        try:
            row = reader.latest()
            state = reader.read_state()
        except shm.SegmentError as exc:
            return self._down(str(exc))
        if row is None:
            return self._down("control process starting (no sample yet)")
        sample = dict(zip(reader.channels, reader.joint_row(row, 0).tolist(), strict=True))  # the first joint
        others = self._others(reader, row, state)
        if not self._was_live:
            log.info("control process live on /dev/shm/%s", self.name)
            self._was_live = True
        driver = self._info.get("driver", "?")
        t_s = sample.get("t_s", math.nan)
        return Snapshot(
            "live",
            f"live: {driver}, t = {t_s:.0f} s",
            sample=sample,
            state=state,
            info=self._info,
            geometry=self.geometry,
            generation=self.generation,
            name=reader.joints[0],
            others=others,
        )

    def _others(self, reader: shm.SegmentReader, row: Any, state: dict[str, float]) -> tuple[JointFrame, ...]:
        """The rig's joints after the first, from the same ring row and state record."""
        if len(reader.joints) < 2:
            return ()
        joints = reader.read_joint_states()
        return tuple(
            JointFrame(name, dict(zip(reader.channels, reader.joint_row(row, j).tolist(), strict=True)),
                       {**state, "load_kg": joints[j]["load_kg"], "reference_rad": joints[j]["reference_rad"]}, g)
            for j, (name, g) in enumerate(zip(reader.joints[1:], self.joint_geometries, strict=True), start=1)
        )  # fmt: skip

    def close(self) -> None:
        """Unmap the segment (never removes it)."""
        self._detach()
