"""The experiment queue's runner, in the API server: campaigns run unattended, and survive restarts.

One task steps the queue every POLL_S. With no entry active it starts the next one when the queue
runs (not paused, not stopped), the loop is idle and untripped, no calibration sequence runs and
the lease is free (or the queue's own): it takes the lease as "queue", switches to the item's
controller, sends the set-point it rests at, waits its settle time, passes its gains through
the stability gate and sends its plan, through the same audited commands as the REST routes.
The entry's run id is written before the plan is sent, so whoever steps the queue next, this
process or the next server after a kill -9, can tell whether the loop took it:

- the run in the control process's runs table: it is followed to its end (an API server
  restart does not stop a run);
- not there but in the catalog: the control process restarted under it; its run (kept, marked
  aborted by the recorder) ends the entry as aborted, queued again if its campaign says so;
- in neither: the command never reached the loop, and the entry goes back to the queue.

Any end but completed (a trip, an abort, a refusal) stops the queue with its reason, latched until
an operator resumes it: a campaign never goes on silently past a fault.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import time
from typing import TYPE_CHECKING, Any

from fastapi import HTTPException

from app.campaigns.store import Entry, QueueState, QueueStore
from app.errors import one_line
from app.experiments.catalog import Catalog
from app.experiments.plans import runs_controller
from app.experiments.runfile import new_run_id
from app.rt.client import Command, ControlClient
from app.rt.commands import Cmd
from app.rt.locks import open_locked
from backend.lease import LeaseHeldError

if TYPE_CHECKING:
    from backend.deps import Services

log = logging.getLogger(__name__)

HOLDER = "queue"
POLL_S = 0.1
QUEUE_LOCK = "queue.lock"
RECORDER_WAIT_S = 30.0
"""How long an interrupted run may take to appear in the catalog (the restarted recorder closes it)."""


def _detail(exc: HTTPException) -> str:
    d = exc.detail
    text = d if isinstance(d, str) else str(d.get("message", d)) if isinstance(d, dict) else str(d)
    return text.splitlines()[0] if text else f"HTTP {exc.status_code}"


class QueueRunner:
    """Steps the queue of `services`' data directory; `status` says what it waits for."""

    def __init__(self, services: Services) -> None:
        self.services = services
        self.store = QueueStore(services.settings.data_root)
        self.catalog = Catalog(services.settings.data_root)
        self.status = "idle"
        self.lease_id: str | None = None
        self._settle: tuple[int, float] | None = None  # (entry_id, when its settle ends, monotonic)
        self._missing_since: dict[int, float] = {}  # an entry whose run neither the loop nor the catalog has
        self._abort_requested: int | None = None
        self._lock_fd: int | None = None

    # -- what the routes call --------------------------------------------------------------

    def publish(self, what: str, entry: Entry | None = None, **extra: Any) -> None:
        st = self.store.state()
        self.services.events.publish("queue", what=what, entry=entry.public() if entry else None,
                                     paused=st.paused, stopped=st.stopped, status=self.status, **extra)  # fmt: skip

    def request_abort(self) -> Entry | None:
        """Abort the active entry's run (kept, marked aborted) and stop the queue; None if none is active."""
        entry = self.store.active()
        if entry is None:
            return None
        self._abort_requested = entry.entry_id
        return entry

    # -- the task --------------------------------------------------------------------------

    async def run(self) -> None:
        """Step the queue until cancelled; only the server holding the data directory's queue lock
        steps it (two servers on one data directory never both start its entries)."""
        lock = self.services.settings.data_root / QUEUE_LOCK
        while self._lock_fd is None:
            self._lock_fd = open_locked(lock)
            if self._lock_fd is None:
                self._wait(f"another server runs this data directory's queue ({lock})")
                await asyncio.sleep(1.0)
        while True:
            try:
                await self.step()
            except Exception:  # the runner must outlive a bad step; the next one retries
                log.exception("queue runner")
            await asyncio.sleep(POLL_S)

    async def close(self) -> None:
        """Server shutdown: release the queue's lease and lock (a running plan goes on in the loop)."""
        if self.lease_id is not None:
            with contextlib.suppress(Exception):
                self.services.leases.release(self.lease_id)
            self.lease_id = None
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def _wait(self, why: str) -> None:
        if why != self.status:
            self.status = why
            self.publish("waiting")

    async def step(self) -> None:
        """One look at the queue: follow the active entry, or start the next."""
        client = self.services.link.peek()
        if client is None or not client.seg.writer_alive(1.0):
            self._wait("waiting for the control process")
            return
        active = self.store.active()
        if active is not None:
            await self._follow(client, active)
            return
        state = self.store.state()
        nxt = self.store.next_queued()
        if nxt is None or not state.runs:
            self._settle = None
            self._release()
            self._wait("idle" if nxt is None else self._held(state))
            return
        await self._start(client, nxt, state)

    @staticmethod
    def _held(state: QueueState) -> str:
        return f"stopped: {state.stopped}" if state.stopped else "paused"

    # -- following a run -------------------------------------------------------------------

    @staticmethod
    def _run_in_loop(client: ControlClient, run_id: str) -> dict[str, Any] | None:
        """The control process's runs-table row of run_id (its status), if it still holds it."""
        newest = int(client.state()["run_seq"])
        for seq in range(newest, max(0, newest - 16), -1):
            info = client.seg.read_run(seq)
            if info is None or not info["doc"]:
                continue
            try:
                doc = json.loads(info["doc"])
            except ValueError:
                continue
            if isinstance(doc, dict) and doc.get("run_id") == run_id:
                return info
        return None

    async def _follow(self, client: ControlClient, entry: Entry) -> None:
        assert entry.run_id is not None, entry
        self._renew()
        info = self._run_in_loop(client, entry.run_id)
        if info is not None:
            self._missing_since.pop(entry.entry_id, None)
            if entry.status == "starting":  # the loop took it (a server killed between send and ack)
                self.store.mark_running(entry.entry_id)
            if info["status"] == "running":
                if self._abort_requested == entry.entry_id:
                    self._abort_requested = None
                    await client.acall(Command(Cmd.ABORT), check=False)
                    self.services.audit.record(HOLDER, "queue.abort", {"run_id": entry.run_id}, "applied")
                self._wait(f"running {entry.campaign_name} item {entry.item_index} ({entry.run_id})")
                return
            self._ended(client, entry, str(info["status"]))
            return
        # Not in the loop's table: a control process that restarted under the run, or a command
        # that never reached the loop. The catalog tells (the recorder closes an interrupted run).
        cat = self.catalog.get(entry.run_id)
        if cat is not None and cat.status != "running":
            self._missing_since.pop(entry.entry_id, None)
            self._interrupted(entry, cat.status)
            return
        first = self._missing_since.setdefault(entry.entry_id, time.monotonic())
        if cat is None and entry.status == "starting":
            self._missing_since.pop(entry.entry_id, None)
            self.store.unstart(entry.entry_id)  # it never ran: it runs when its turn comes again
            self.publish("requeued", self.store.get(entry.entry_id))
            return
        if time.monotonic() - first < RECORDER_WAIT_S:
            self._wait(f"waiting for the recorder to close run {entry.run_id}")
            return
        self._missing_since.pop(entry.entry_id, None)
        self._interrupted(entry, "aborted", recorded=cat is not None)

    def _ended(self, client: ControlClient, entry: Entry, status: str) -> None:
        """The loop ended the entry's plan: completed, or aborted (a trip, an abort) → the queue stops."""
        self._settle = None
        if status == "completed":
            self.store.finish(entry.entry_id, "completed")
            self.publish("completed", self.store.get(entry.entry_id))
            return
        st = client.state()
        fault = client.fault_name(st["fault"]) if st["fault"] else None
        why = f"tripped: {fault}" if fault else "aborted"
        self.store.finish(entry.entry_id, "failed" if fault else "aborted", why)
        self._stop(f"{entry.campaign_name} item {entry.item_index} (run {entry.run_id}) {why}")
        self.publish("stopped", self.store.get(entry.entry_id))

    def _interrupted(self, entry: Entry, status: str, recorded: bool = True) -> None:
        """The control process restarted under the run: its run is kept (aborted) and the queue goes
        on; the entry runs again only if its campaign asks for it."""
        self._settle = None
        if status == "completed":  # it ended before the restart; the loop's table is gone
            self.store.finish(entry.entry_id, "completed")
            self.publish("completed", self.store.get(entry.entry_id))
            return
        why = "interrupted by a restart of the control process" + ("" if recorded else " (no data recorded)")
        self.store.finish(entry.entry_id, "aborted", why)
        again = self.store.requeue(entry) if entry.requeue_interrupted else None
        self.publish("interrupted", self.store.get(entry.entry_id), requeued=again.entry_id if again else None)

    def _stop(self, reason: str) -> None:
        self.store.set_state(stopped=reason)
        self.status = f"stopped: {reason}"
        self._release()
        log.warning("queue stopped: %s", reason)

    # -- starting the next -----------------------------------------------------------------

    def _take_lease(self, state: QueueState) -> bool:
        """The queue may command the loop: the lease is free (it takes it as "queue") or its own, or
        the operator who added or resumed the queue holds it (it runs under theirs)."""
        cur = self.services.leases.current()
        if cur is not None and cur.holder != HOLDER and cur.holder == state.allowed_by:
            self.lease_id = None
            return True
        try:
            lease, _ = self.services.leases.acquire(HOLDER, False, self.lease_id)
        except LeaseHeldError:
            self._wait(f"waiting for the lease ({cur.holder if cur else '?'} holds it)")
            self.lease_id = None
            return False
        if lease.lease_id != self.lease_id:
            self.services.audit.record(HOLDER, "lease.take", {}, "applied")
            self.services.events.publish("lease", holder=HOLDER)
        self.lease_id = lease.lease_id
        return True

    def _renew(self) -> None:
        if self.lease_id is not None:
            try:
                lease, _ = self.services.leases.acquire(HOLDER, False, self.lease_id)
                self.lease_id = lease.lease_id
            except LeaseHeldError:  # an operator took it over: the run goes on; the next waits
                self.lease_id = None

    def _release(self) -> None:
        if self.lease_id is not None:
            self.services.leases.release(self.lease_id)
            self.services.events.publish("lease", holder=None)
            self.lease_id = None

    async def _start(self, client: ControlClient, entry: Entry, state: QueueState) -> None:
        from backend.commands import audited
        from backend.gate import stability_gate

        st = client.state()
        if st["fault"]:
            self._wait(f"waiting: the loop is tripped ({client.fault_name(st['fault'])}); reset it")
            return
        if st["plan_active"] or self.services.calibration.running():
            self._wait("waiting: another experiment is running")
            return
        if not self._take_lease(state):
            return
        item = entry.item
        try:
            if self._settle is None or self._settle[0] != entry.entry_id:
                # Rest at the item's set-point under its controller, then settle there.
                if runs_controller(item.plan):
                    if client.presets[int(st["controller"])] != item.controller:
                        await audited(self.services, HOLDER, "mode", {"mode": item.controller}, client,
                                      lambda: client.controller_command(item.controller))  # fmt: skip
                    await audited(self.services, HOLDER, "setpoint", {"angle_rad": item.rest_rad}, client,
                                  lambda: client.setpoint_command(item.rest_rad), "angle_rad")  # fmt: skip
                self._settle = (entry.entry_id, time.monotonic() + float(item.settle_s))
                self._wait(f"settling before {entry.campaign_name} item {entry.item_index}")
            if time.monotonic() < self._settle[1]:
                return
            request = item.model_dump(mode="json", include={"plan", "controller", "gains", "force"})
            gains = None
            if item.gains:
                gains, _ = await stability_gate(self.services, client, HOLDER, "queue.experiment", request,
                                                item.controller, item.gains, item.force, item.plan)  # fmt: skip
            run_id = new_run_id()
            campaign = {"id": entry.campaign_id, "name": entry.campaign_name, "item": entry.item_index,
                        "repeat": entry.repeat_index, "entry": entry.entry_id}  # fmt: skip
            command = client.plan_command(item.plan, item.controller, gains, run_id=run_id,
                                          meta={"who": HOLDER, "campaign": campaign})  # fmt: skip
        except HTTPException as exc:
            self._refused(entry, _detail(exc))
            return
        except ValueError as exc:  # the plan does not fit this rig (its joint limits)
            self._refused(entry, one_line(exc))
            return
        self.store.mark_starting(entry.entry_id, run_id)  # before the send: a restart looks for this run
        self._settle = None
        try:
            await audited(self.services, HOLDER, "queue.experiment", {**request, "campaign": campaign}, client,
                          lambda: command)  # fmt: skip
        except HTTPException as exc:
            self.store.finish(entry.entry_id, "failed", _detail(exc))
            self._stop(f"{entry.campaign_name} item {entry.item_index} refused: {_detail(exc)}")
            self.publish("stopped", self.store.get(entry.entry_id))
            return
        self.store.mark_running(entry.entry_id)
        self._wait(f"running {entry.campaign_name} item {entry.item_index} ({run_id})")
        self.publish("started", self.store.get(entry.entry_id))

    def _refused(self, entry: Entry, why: str) -> None:
        """The entry cannot start (the gate, a refusal of the loop): it stays queued, the queue stops."""
        self._settle = None
        self._stop(f"{entry.campaign_name} item {entry.item_index} cannot start: {why}")
        self.publish("stopped", entry)

    # -- what the routes show --------------------------------------------------------------

    def public(self) -> dict[str, Any]:
        """The queue as GET /api/queue answers (QueuePublic)."""
        st = self.store.state()
        active = self.store.active()
        queued = self.store.entries(("queued",))
        eta = sum(float(e.item.plan.duration_s) + float(e.item.settle_s) for e in queued)
        if active is not None:
            eta += float(active.item.plan.duration_s)  # at most: the loop's plan time is not asked here
        return {"paused": st.paused, "stopped": st.stopped, "status": self.status, "allowed_by": st.allowed_by,
                "active": active.public() if active else None, "queued": [e.public() for e in queued],
                "eta_s": round(eta, 3)}  # fmt: skip
