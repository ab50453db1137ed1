"""Events for `/ws/events`: mode and gain changes, trips, runs, leases.

The server publishes what it does (gains, leases) and a watcher turns the control
process's state into events (mode changes, trips, run started/progress/finished) and the
catalog into `run_saved` (the recorder has written the run's file). One event per fact: a run
started by this server, another client or the CLI is announced once, by the watcher, with
what its command said (run_id, plan, controller). Each subscriber has a bounded queue: a slow
client loses its oldest events, never delays others.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from app.experiments.audit import AuditLog
from app.experiments.catalog import Catalog
from app.rt.client import Trip
from app.rt.shm import PlanStatus, run_doc

log = logging.getLogger(__name__)


class EventBus:
    """Fan-out of events to WebSocket subscribers."""

    def __init__(self, queue_size: int = 256) -> None:
        self.queue_size = queue_size
        self._subscribers: set[asyncio.Queue[dict[str, Any]]] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._lock = threading.Lock()
        self.seq = 0

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop

    def subscribe(self) -> asyncio.Queue[dict[str, Any]]:
        q: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=self.queue_size)
        self._subscribers.add(q)
        return q

    def unsubscribe(self, q: asyncio.Queue[dict[str, Any]]) -> None:
        self._subscribers.discard(q)

    def publish(self, event_type: str, **data: Any) -> None:
        """From any thread (sync routes run in a thread pool, async ones on the loop).

        Every event goes through the loop's queue of callbacks, numbered under a lock, so
        subscribers get them in seq order whichever thread published them.
        """
        with self._lock:
            self.seq += 1
            event = {**data, "type": event_type, "seq": self.seq, "wall_s": time.time()}  # the bus's keys win
            if self._loop is not None:
                self._loop.call_soon_threadsafe(self._deliver, event)

    def _deliver(self, event: dict[str, Any]) -> None:
        for q in list(self._subscribers):
            if q.full():
                with contextlib.suppress(asyncio.QueueEmpty):
                    q.get_nowait()  # the slow client loses its oldest event
            q.put_nowait(event)


SAVED_WAIT_S = 120.0
"""How long a finished run is looked for in the catalog (a recorder that is down saves it later)."""


def _run_started(info: dict[str, Any], presets: list[str]) -> dict[str, Any]:
    """A run_started event's fields from the segment's runs table (its command's text as JSON)."""
    doc = run_doc(info)
    plan = doc.get("plan")
    idx = int(info["controller"])
    return {
        "run_seq": info["seq"],
        "kind": info["kind"],
        "run_id": doc.get("run_id"),
        "plan": plan.get("kind") if isinstance(plan, dict) else None,
        "controller": presets[idx] if 0 <= idx < len(presets) else None,
    }


class SavedWatch:
    """Finished runs looked for in the catalog until the recorder has saved them: then one
    `run_saved` each (the panel's tables refresh on it, not on a guess of the recorder's pace)."""

    def __init__(self, data_root: Path | None) -> None:
        self.catalog = Catalog(data_root) if data_root is not None else None
        self.pending: dict[str, float] = {}  # run_id → when it is no longer looked for

    def expect(self, run_id: str | None) -> None:
        if run_id and self.catalog is not None:
            self.pending[run_id] = time.monotonic() + SAVED_WAIT_S

    def saved(self) -> list[tuple[str, str]]:
        """The pending runs the catalog now holds as finished: (run_id, status); they are done."""
        if not self.pending or self.catalog is None:
            return []
        out = []
        now = time.monotonic()
        for run_id, until in list(self.pending.items()):
            entry = self.catalog.get(run_id)
            if entry is not None and entry.status != "running":
                out.append((run_id, entry.status))
                del self.pending[run_id]
            elif now > until:
                del self.pending[run_id]
        return out


TRIP_DETAIL_WAIT_S = 0.5
"""How long a trip's event waits for the loop's description of it (it describes each at its next
10 Hz service); past this it goes out with the cause alone."""


def _described_trip(client: Any, key: tuple[int, float, int], last: dict[str, Any]) -> Trip | None:
    """The latched trip `key` once the loop has described it (or TRIP_DETAIL_WAIT_S after first
    seeing it); None while its description is on its way."""
    trip: Trip | None = client.trip()
    if trip is None:
        return None
    seen_key, seen_s = last.get("trip_seen", (None, 0.0))
    if seen_key != key:
        seen_s = time.monotonic()
        last["trip_seen"] = (key, seen_s)
    if trip.detail is None and time.monotonic() - seen_s < TRIP_DETAIL_WAIT_S:
        return None
    return trip


def _audit_trip(audit: AuditLog, trip: Trip, boot_ns: int) -> None:
    """The trip in the audit log, once per trip of a control process (a restarted server seeing
    the same latched trip again does not record it twice)."""
    request = {"cause": trip.cause, "t_s": trip.t_s, "control_boot_ns": boot_ns}
    if any(e["request"] == request for e in audit.list(limit=20, segment=audit.segment, action="trip")):
        return
    audit.record("control loop", "trip", request, "tripped", trip.sentence())


async def watch_state(
    bus: EventBus,
    link: Any,
    period_s: float = 0.05,
    data_root: Path | None = None,
    on_trip: Callable[[], object] | None = None,
    audit: AuditLog | None = None,
) -> None:
    """Turn the control process's state into events (mode, trip, run, process up/down), and the
    catalog into run_saved; `on_trip` runs after each trip's event (it ends a replay). Each trip
    is also an `audit` entry (who: the control loop), with what the loop says it saw."""
    last: dict[str, Any] = {}
    saved = SavedWatch(data_root)
    while True:
        await asyncio.sleep(period_s)
        try:
            if saved.pending:  # a catalog query off the event loop, only while a run awaits its file
                for saved_id, saved_status in await asyncio.to_thread(saved.saved):
                    bus.publish("run_saved", run_id=saved_id, status=saved_status)
            client = link.peek()
            alive = client is not None and client.seg.writer_alive(1.0)
            if last.get("alive") != alive:
                bus.publish("control", alive=alive)
                last["alive"] = alive
            if client is None or not alive:
                continue
            st = client.state()
            presets = client.presets
            mode = presets[int(st["controller"])] if 0 <= int(st["controller"]) < len(presets) else "?"
            if last.get("mode") != mode:
                bus.publish("mode", mode=mode)
                last["mode"] = mode
            # A trip is its (fault, time): a reset and a new trip between two polls (a dead device
            # trips again on the tick after its reset) is a reset and another trip, not no change.
            fault = int(st["fault"])
            key = (fault, float(st["fault_t_s"]), client.seg.boot_ns) if fault else None
            if last.get("trip", "unseen") != key:
                if key is None:
                    if last.get("trip", "unseen") != "unseen":
                        bus.publish("reset")
                    last["trip"] = None
                elif (trip := _described_trip(client, key, last)) is not None:
                    if last.get("trip") not in (None, "unseen"):
                        bus.publish("reset")  # the last one was reset unseen
                    bus.publish("trip", cause=trip.cause, t_s=trip.t_s, detail=trip.detail)
                    if audit is not None:
                        _audit_trip(audit, trip, client.seg.boot_ns)
                    if on_trip is not None:
                        on_trip()
                    last["trip"] = key
            run_seq = int(st["run_seq"])
            if last.get("run_seq", run_seq) != run_seq:
                info = client.seg.read_run(run_seq)
                if info is not None:
                    bus.publish("run_started", **_run_started(info, list(presets)))
            last["run_seq"] = run_seq
            status = int(st["plan_status"])
            if st["plan_active"]:
                duration = st["plan_duration_s"] or 1.0
                progress = round(min(1.0, st["plan_t_s"] / duration), 2)
                if last.get("progress") != progress:
                    bus.publish("run_progress", progress=progress, t_s=st["plan_t_s"])
                    last["progress"] = progress
            # A plan's end is a new (plan_seq, status) that is final: seen even when the plan ran
            # between two polls (faster than real time a 3 s plan takes 10 ms).
            plan_key = (int(st["plan_seq"]), status)
            if "plan_key" in last and last["plan_key"] != plan_key and status in (PlanStatus.COMPLETED,
                                                                                   PlanStatus.ABORTED):  # fmt: skip
                run_id = _plan_run_id(client, st)
                bus.publish("run_finished", run_id=run_id, status=PlanStatus(status).name.lower())
                saved.expect(run_id)
                last.pop("progress", None)
            last["plan_key"] = plan_key
        except Exception:  # the watcher must outlive a bad read
            log.exception("event watcher")


def _plan_run_id(client: Any, st: dict[str, Any]) -> str | None:
    """The run_id of the plan that just ended (its run in the segment's runs table)."""
    info = client.seg.read_run(int(st.get("plan_run", 0)))
    if info is None:
        return None
    return _run_started(info, list(client.presets))["run_id"]
