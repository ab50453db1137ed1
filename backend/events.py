"""Events for `/ws/events`: mode and gain changes, trips, runs, leases.

The server publishes what it does (gains, leases) and a watcher turns the control
process's state into events (mode changes, trips, run started/progress/finished). Each
subscriber has a bounded queue: a slow client loses its oldest events, never delays others.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from typing import Any

from app.rt.shm import PlanStatus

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
            event = {"type": event_type, "seq": self.seq, "wall_s": time.time(), **data}
            if self._loop is not None:
                self._loop.call_soon_threadsafe(self._deliver, event)

    def _deliver(self, event: dict[str, Any]) -> None:
        for q in list(self._subscribers):
            if q.full():
                with contextlib.suppress(asyncio.QueueEmpty):
                    q.get_nowait()  # the slow client loses its oldest event
            q.put_nowait(event)


async def watch_state(bus: EventBus, link: Any, period_s: float = 0.05) -> None:
    """Turn the control process's state into events (mode, trip, run, process up/down)."""
    last: dict[str, Any] = {}
    while True:
        await asyncio.sleep(period_s)
        try:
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
            fault = int(st["fault"])
            if last.get("fault") != fault:
                if fault:
                    bus.publish("trip", cause=client.fault_name(fault), t_s=st["fault_t_s"])
                elif "fault" in last:
                    bus.publish("reset")
                last["fault"] = fault
            run_seq = int(st["run_seq"])
            if last.get("run_seq", run_seq) != run_seq:
                info = client.seg.read_run(run_seq)
                if info is not None:
                    bus.publish("run_started", run_seq=run_seq, kind=info["kind"])
            last["run_seq"] = run_seq
            status = int(st["plan_status"])
            if st["plan_active"]:
                duration = st["plan_duration_s"] or 1.0
                progress = round(min(1.0, st["plan_t_s"] / duration), 2)
                if last.get("progress") != progress:
                    bus.publish("run_progress", progress=progress, t_s=st["plan_t_s"])
                    last["progress"] = progress
            elif last.get("plan_status") == PlanStatus.RUNNING and status in (PlanStatus.COMPLETED, PlanStatus.ABORTED):
                bus.publish("run_finished", status=PlanStatus(status).name.lower())
                last.pop("progress", None)
            last["plan_status"] = status
        except Exception:  # the watcher must outlive a bad read
            log.exception("event watcher")
