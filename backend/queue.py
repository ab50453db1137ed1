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
import collections
import contextlib
import logging
import os
import time
from dataclasses import replace
from typing import Any

from app.campaigns.store import Entry, QueueState, QueueStore
from app.channels import CH
from app.experiments.catalog import Catalog
from app.experiments.plans import runs_controller
from app.rt import shm
from app.rt.client import Command, ControlClient
from app.rt.commands import Cmd
from app.rt.locks import open_locked
from app.rt.shm import run_doc
from app.rt.trips import HOW_TO_RESET
from backend.commands import audited
from backend.context import Services
from backend.control import active_preset
from backend.lease import QUEUE_HOLDER, LeaseHeldError
from backend.plans import prepare_plan, send_plan
from backend.refusals import InvalidError, RefusedError, UnavailableError

log = logging.getLogger(__name__)

HOLDER = QUEUE_HOLDER
POLL_S = 0.1
REST_TOLERANCE_RAD = 0.02
"""How close to rest_rad the joint must be (and REST_SPEED_RAD_S how still) before a run starts."""
REST_SPEED_RAD_S = 0.05
REST_GRACE_S = 10.0
"""Beyond settle_s, how long the joint may take to come to rest before the queue stops: did not settle.
Both are in the loop's time (a rig's settling is physics: at --speed max it takes less wall time)."""
TAKE_GRACE_S = 2.0
"""How long a command the same control process has not entered may still be in its mailbox."""
QUEUE_LOCK = "queue.lock"
RECORDER_WAIT_S = 30.0
"""How long an interrupted run may take to appear in the catalog (the restarted recorder closes it)."""
PACE_WINDOW_S = 5.0


class LoopPace:
    """The loop's seconds per wall second: its --speed, or at --speed max (speed 0) as measured
    from its samples' times over the last PACE_WINDOW_S of wall time. The ETA's divisor."""

    def __init__(self) -> None:
        self._seen: collections.deque[tuple[float, float]] = collections.deque()
        self._boot_ns = 0

    def observe(self, wall_s: float, loop_s: float, boot_ns: int = 0) -> None:
        if boot_ns != self._boot_ns or (self._seen and loop_s < self._seen[-1][1]):  # a new control process
            self._seen.clear()
            self._boot_ns = boot_ns
        self._seen.append((wall_s, loop_s))
        while wall_s - self._seen[0][0] > PACE_WINDOW_S:
            self._seen.popleft()

    def rate(self, speed: float) -> float:
        if speed > 0:
            return speed
        if not self._seen:
            return 1.0
        (w0, t0), (w1, t1) = self._seen[0], self._seen[-1]
        if w1 - w0 < 0.5 or t1 <= t0:
            return 1.0  # not measured yet: as in real time
        return (t1 - t0) / (w1 - w0)


async def audited_abort(services: Services, client: ControlClient, run_id: str) -> None:
    """Abort the running plan as the queue, through the audited command path (its ack recorded)."""
    with contextlib.suppress(RefusedError):  # refused: the plan ended meanwhile; its end is followed
        await audited(services, HOLDER, "queue.abort", {"run_id": run_id}, client, lambda: Command(Cmd.ABORT))


def item_joint(client: ControlClient, item: Any) -> int:
    """The rig joint a campaign item runs on (its index): the one it names, else a path's first, else
    the rig's first; InvalidError naming the item's joint when the live rig has none so named."""
    name = item.joint if item.joint is not None else (getattr(item.plan, "joints", None) or [None])[0]
    try:
        return client.seg.joint_index(name)
    except shm.SegmentError as exc:
        raise InvalidError(str(exc)) from None


def _experiment_request(entry: Entry) -> tuple[dict[str, Any], dict[str, Any]]:
    """An entry's experiment as the audit records it (plan, controller, gains, force), and the
    campaign it belongs to (what its run's metadata and audit entry name)."""
    request = entry.item.model_dump(mode="json", include={"plan", "controller", "gains", "force"})
    if entry.item.joint is not None:
        request["joint"] = entry.item.joint
    campaign = {"id": entry.campaign_id, "name": entry.campaign_name, "item": entry.item_index,
                "repeat": entry.repeat_index, "entry": entry.entry_id}  # fmt: skip
    return request, campaign


class QueueRunner:
    """Steps the queue of `services`' data directory; `status` says what it waits for."""

    def __init__(self, services: Services) -> None:
        self.services = services
        self.store = QueueStore(services.settings.data_root)
        self.catalog = Catalog(services.settings.data_root)
        self.status = "idle"
        self.lease_id: str | None = None
        # (entry_id, the control process's boot stamp, when its settle ends in that loop's time)
        self._settle: tuple[int, int, float] | None = None
        self._pace = LoopPace()
        self._missing_since_s: dict[int, float] = {}  # an entry whose run neither the loop nor the catalog has
        self._seen_boot: dict[int, int] = {}  # the control process this runner saw an entry running in
        self._lock_fd: int | None = None
        self.allowed_lease: str | None = None  # the lease of whoever added or resumed the queue (this server's)

    # -- what the routes call --------------------------------------------------------------

    def publish(self, what: str, entry: Entry | None = None, **extra: Any) -> None:
        """A `queue` event: what happened, to which entry, and the queue's state after it."""
        st = self.store.state()
        self.services.events.publish("queue", what=what, entry=entry.public() if entry else None,
                                     paused=st.paused, stopped=st.stopped, status=self.status, **extra)  # fmt: skip

    def request_abort(self, stop: str) -> Entry | None:
        """Abort the active entry's run (kept, marked aborted) and stop the queue with `stop`; None if
        none is active. The request is stored, so a runner that restarts still carries it out."""
        entry = self.store.active()
        if entry is None:
            return None
        self.store.set_state(stopped=stop, abort_entry=entry.entry_id)
        return entry

    def allow(self, lease_id: str | None) -> None:
        """The queue may run under this lease (its holder added or resumed it) while it is current."""
        self.allowed_lease = lease_id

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
        self.store.close()  # every thread's SQLite connections (a server made per test would keep them)
        self.catalog.close()

    def _wait(self, why: str) -> None:
        """Say what the runner waits for (a `queue` event when it changes)."""
        if why != self.status:
            self.status = why
            self.publish("waiting")

    async def step(self) -> None:
        """One look at the queue: follow the active entry, or start the next."""
        client = self.services.link.peek()
        if client is None or not client.seg.writer_alive(1.0):
            self._settle = None  # a rest is taken again, on the next control process
            self._wait("waiting for the control process")
            return
        now = self._loop_s(client)
        if now is not None:
            self._pace.observe(time.monotonic(), now, client.seg.boot_ns)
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
    def _row_of(client: ControlClient, seq: int | None, run_id: str) -> dict[str, Any] | None:
        """Row `seq` of the control process's runs table if it is still run_id's (16 rows are kept)."""
        if not seq:
            return None
        info = client.seg.read_run(int(seq))
        return info if info is not None and run_doc(info).get("run_id") == run_id else None

    async def _follow(self, client: ControlClient, entry: Entry) -> None:
        """The active entry: in the control process it was sent to, or after that process is gone."""
        assert entry.run_id is not None, entry
        self._renew()
        if entry.control_boot_ns == client.seg.boot_ns:
            await self._follow_here(client, entry)
        else:
            self._follow_gone(entry)

    async def _follow_here(self, client: ControlClient, entry: Entry) -> None:
        run_id = str(entry.run_id)
        if client.seg.stopping:  # its stop ends the run as aborted: no operator's abort, no trip
            self._wait(f"waiting: the control process running {entry.campaign_name} item {entry.item_index} "
                       "is stopping")  # fmt: skip
            return  # whoever follows next finds the run interrupted (_follow_gone)
        st = client.state()
        current = int(st["plan_run"])
        if entry.status == "starting":
            info = self._row_of(client, current, run_id)
            if info is None:  # not yet in the loop's table: still in its mailbox, or never sent
                first = self._missing_since_s.setdefault(entry.entry_id, time.monotonic())
                if time.monotonic() - first >= TAKE_GRACE_S:
                    self._missing_since_s.pop(entry.entry_id, None)
                    self.store.unstart(entry.entry_id)  # it never ran: it runs when its turn comes again
                    self.publish("requeued", self.store.get(entry.entry_id))
                return
            self.store.mark_running(entry.entry_id, current)  # a server killed between send and ack
            self._audit_late_start(entry, run_id)
            entry = self.store.get(entry.entry_id) or entry
        self._missing_since_s.pop(entry.entry_id, None)
        self._seen_boot[entry.entry_id] = client.seg.boot_ns
        running = bool(st["plan_active"]) and current == entry.plan_run
        if running:
            if self.store.state().abort_entry == entry.entry_id:
                await audited_abort(self.services, client, run_id)
                self.store.set_state(abort_entry=None)
            self._wait(f"running {entry.campaign_name} item {entry.item_index} ({run_id})")
            return
        info = self._row_of(client, entry.plan_run, run_id)
        if info is not None and info["status"] != "running":
            self._ended(client, entry, str(info["status"]))
            return
        # Its row is gone (16 newer rows: free recordings during it): the catalog has its end.
        cat = self.catalog.get(run_id)
        if cat is not None and cat.status != "running":
            self._ended(client, entry, cat.status)
        else:
            self._wait(f"waiting for the recorder to close run {run_id}")

    def _audit_late_start(self, entry: Entry, run_id: str) -> None:
        """The loop runs an entry whose start was never acknowledged here (the ack came too late, or
        a server was killed between send and ack): the audit log says it was applied after all."""
        request, campaign = _experiment_request(entry)
        why = f"found running in the loop as {run_id}; its start was not acknowledged in time"
        self.services.audit.record(HOLDER, "queue.experiment", {**request, "campaign": campaign}, "applied", why)

    def _follow_gone(self, entry: Entry) -> None:
        """The control process the entry was sent to is gone: its run, if a recorder saw it, is kept
        and closed as aborted by the (restarted) recorder; else it never ran."""
        run_id = str(entry.run_id)
        cat = self.catalog.get(run_id)
        journal = (self.catalog.root / "runs").glob(f"{run_id}.*")
        first = self._missing_since_s.setdefault(entry.entry_id, time.monotonic())
        waited = time.monotonic() - first >= RECORDER_WAIT_S
        if cat is None and not any(journal):
            if entry.status == "starting" or waited:
                self._missing_since_s.pop(entry.entry_id, None)
                if entry.status == "starting":
                    self.store.unstart(entry.entry_id)
                    self.publish("requeued", self.store.get(entry.entry_id))
                else:
                    self._interrupted(entry, recorded=False)
                return
        elif cat is not None and cat.status != "running":
            self._missing_since_s.pop(entry.entry_id, None)
            if cat.status == "completed":  # it ended before the restart; the loop's table is gone
                self.store.finish(entry.entry_id, "completed")
                self.publish("completed", self.store.get(entry.entry_id))
            else:
                self._interrupted(entry)
            return
        self._wait(f"waiting for the recorder to close run {run_id}")

    def _ended(self, client: ControlClient, entry: Entry, status: str) -> None:
        """The loop ended the entry's plan: completed, or aborted (a trip, an abort) → the queue stops."""
        self._settle = None
        self._seen_boot.pop(entry.entry_id, None)
        if status == "completed":
            self.store.finish(entry.entry_id, "completed")
            self.publish("completed", self.store.get(entry.entry_id))
            return
        trip = client.trip()
        fault = trip.cause if trip is not None else None
        why = f"tripped: {trip.sentence()}" if trip is not None else "aborted"
        held = self.store.state().stopped  # an operator's abort has said why already
        reason = held or f"{entry.campaign_name} item {entry.item_index} (run {entry.run_id}) {why}"
        self.store.finish(entry.entry_id, "failed" if fault else "aborted", why, stop=reason)
        self.store.set_state(abort_entry=None)
        self._halted(reason)
        self.publish("stopped", self.store.get(entry.entry_id))

    def _interrupted(self, entry: Entry, recorded: bool = True) -> None:
        """The control process died under the run: its run is kept (aborted). After a restart of the
        whole rig the queue goes on (the entry again if its campaign asks); a control process that
        died under this running server stops it."""
        self._settle = None
        under_us = entry.entry_id in self._seen_boot
        self._seen_boot.pop(entry.entry_id, None)
        why = "interrupted by a restart of the control process" + ("" if recorded else " (no data recorded)")
        stop = (
            f"{entry.campaign_name} item {entry.item_index}: the control process died during it" if under_us else None
        )
        again = self.store.finish(entry.entry_id, "aborted", why, stop=stop, requeue=entry.requeue_interrupted)
        self.store.set_state(abort_entry=None)
        if stop is not None:
            self._halted(stop)
        self.publish("interrupted", self.store.get(entry.entry_id), requeued=again.entry_id if again else None)

    def _halted(self, reason: str) -> None:
        """The queue stopped (its store says so already): release the rig, say why."""
        self._settle = None
        self.status = f"stopped: {reason}"
        self._release()
        log.warning("queue stopped: %s", reason)

    def _stop(self, reason: str) -> None:
        self.store.set_state(stopped=reason)
        self._halted(reason)

    # -- starting the next -----------------------------------------------------------------

    def _may_command(self) -> bool:
        """Whether the queue may send a command now (checked right before each send, no await between):
        the lease is its own, or the current lease is the one it was allowed to run under."""
        cur = self.services.leases.current()
        if cur is None:
            return False
        return cur.lease_id == self.lease_id or (self.allowed_lease is not None and cur.lease_id == self.allowed_lease)

    def _take_lease(self) -> bool:
        """Have the right to command: the lease free (taken as "queue") or the queue's own, or the
        lease of whoever added or resumed the queue (it runs under theirs while it is current)."""
        cur = self.services.leases.current()
        if cur is not None and self.allowed_lease is not None and cur.lease_id == self.allowed_lease:
            self.lease_id = None
            return True
        try:
            lease, _ = self.services.leases.acquire(HOLDER, False, self.lease_id)
        except LeaseHeldError:
            self._settle = None  # a rest is taken again when the lease comes back
            self._wait(f"waiting for the lease ({cur.holder if cur else '?'} holds it)")
            self.lease_id = None
            return False
        if lease.lease_id != self.lease_id:
            self.services.audit.record(HOLDER, "lease.take", {}, "applied")
            self.services.events.publish("lease", holder=HOLDER)
        self.lease_id = lease.lease_id
        return True

    def _renew(self) -> None:
        """Keep the queue's own lease while its run goes on (never re-take one an operator took)."""
        if self.lease_id is not None:
            cur = self.services.leases.current()
            if cur is None or cur.lease_id != self.lease_id:  # taken over, or lapsed: the next entry waits
                self.lease_id = None
                return
            lease, _ = self.services.leases.acquire(HOLDER, False, self.lease_id)
            self.lease_id = lease.lease_id

    def _release(self) -> None:
        """Give the queue's own lease back (an idle, paused or stopped queue holds no rig)."""
        if self.lease_id is not None:
            self.services.leases.release(self.lease_id)
            self.services.events.publish("lease", holder=None)
            self.lease_id = None

    @staticmethod
    def _loop_s(client: ControlClient) -> float | None:
        """The loop's time: its last sample's t_s (None before its first)."""
        row = client.seg.latest()
        return None if row is None else float(row[CH["t_s"]])

    def _at_rest(self, client: ControlClient, item: Any, joint: int) -> bool:
        """The item's joint within REST_TOLERANCE_RAD of rest_rad and slower than REST_SPEED_RAD_S."""
        row = client.seg.latest()
        if row is None:
            return False
        row = client.seg.joint_row(row, joint)
        angle, speed = float(row[CH["angle_rad"]]), float(row[CH["velocity_rad_s"]])
        return abs(angle - float(item.rest_rad)) <= REST_TOLERANCE_RAD and abs(speed) <= REST_SPEED_RAD_S

    async def _start(self, client: ControlClient, entry: Entry, state: QueueState) -> None:
        """Rest, settle, gate, send: each step a poll, so a pause, a trip or a lost lease is seen."""
        st = client.state()
        settling = self._settle is not None and self._settle[:2] == (entry.entry_id, client.seg.boot_ns)
        trip = client.trip()
        if trip is not None:
            if settling:  # the queue had the rig: a trip while it rested it is the campaign's
                self._stop(f"{entry.campaign_name} item {entry.item_index}: tripped "
                           f"({trip.sentence()}) while settling before it")  # fmt: skip
                self.publish("stopped", entry)
            else:
                self._wait(f"waiting: the loop is tripped ({trip.sentence()}); {HOW_TO_RESET}")
            return
        if st["plan_active"] or self.services.calibration.running():
            self._settle = None
            self._wait("waiting: another experiment is running")
            return
        if not self._take_lease():
            return
        item = entry.item
        closed_loop = runs_controller(item.plan)
        try:
            joint = item_joint(client, item)  # the item's joint of this rig (InvalidError: the rig has none so named)
            named = {"joint": client.seg.joints[joint]} if joint else {}
            if not settling:
                # Rest at the item's set-point under its controller, then settle there.
                if closed_loop:
                    if client.presets[active_preset(client, joint)] != item.controller and self._may_command():
                        switch = client.controller_command(item.controller)._replace(joint=joint)
                        await audited(self.services, HOLDER, "mode", {"mode": item.controller, **named}, client,
                                      lambda: switch)  # fmt: skip
                    if self._may_command():
                        await audited(self.services, HOLDER, "setpoint", {"angle_rad": item.rest_rad, **named},
                                      client, lambda: client.setpoint_command(item.rest_rad)._replace(joint=joint),
                                      "angle_rad")  # fmt: skip
                start = self._loop_s(client)
                if start is None:
                    self._wait("waiting for the loop's first sample")
                    return
                self._settle = (entry.entry_id, client.seg.boot_ns, start + float(item.settle_s))
                self._wait(f"settling before {entry.campaign_name} item {entry.item_index}")
            assert self._settle is not None
            now = self._loop_s(client)
            if now is None or now < self._settle[2]:
                return
            if closed_loop and not self._at_rest(client, item, joint):
                if now < self._settle[2] + REST_GRACE_S:
                    self._wait(f"settling before {entry.campaign_name} item {entry.item_index}: not at rest yet")
                    return
                self._refused(entry, f"the joint did not come to rest at {item.rest_rad:g} rad "
                                     f"(within {REST_TOLERANCE_RAD} rad, {REST_SPEED_RAD_S} rad/s)")  # fmt: skip
                return
            request, campaign = _experiment_request(entry)
            plan_start = await prepare_plan(self.services, client, HOLDER, "queue.experiment", request, item.plan,
                                       item.controller, item.gains, item.force, {"campaign": campaign},
                                       joint=joint if item.joint is not None else None)  # fmt: skip
        except UnavailableError as exc:  # no answer in time (a loop busy a moment): asked again next step
            self._settle = None
            self._wait(f"waiting: the loop did not answer before {entry.campaign_name} item "
                       f"{entry.item_index} ({exc.text()})")  # fmt: skip
            return
        except RefusedError as exc:  # the gate, or a plan that does not fit this rig (its joint limits)
            self._refused(entry, exc.text())
            return
        # Just before the send, nothing awaited in between: still allowed, still runs, still queued.
        if not self._may_command() or not self.store.state().runs:
            self._settle = None
            return
        if not self.store.mark_starting(entry.entry_id, plan_start.run_id, client.seg.boot_ns):  # removed meanwhile
            self._settle = None
            return
        self._settle = None
        try:
            await send_plan(self.services, client, replace(plan_start, request={**request, "campaign": campaign}))
        except UnavailableError as exc:  # no answer in time: the loop may have it; _follow finds out
            self._wait(f"waiting: the loop did not answer the start of {entry.campaign_name} item "
                       f"{entry.item_index} ({exc.text()})")  # fmt: skip
            return
        except RefusedError as exc:  # the loop refused it: it never ran, so it stays queued, and the queue stops
            reason = f"{entry.campaign_name} item {entry.item_index} refused: {exc.text()}"
            self.store.unstart(entry.entry_id, stop=reason)
            self._halted(reason)
            self.publish("stopped", self.store.get(entry.entry_id))
            return
        self.store.mark_running(entry.entry_id, int(client.state()["plan_run"]))
        self._seen_boot[entry.entry_id] = client.seg.boot_ns
        self._wait(f"running {entry.campaign_name} item {entry.item_index} ({plan_start.run_id})")
        self.publish("started", self.store.get(entry.entry_id))

    def _refused(self, entry: Entry, why: str) -> None:
        """The entry cannot start (the gate, the rig's limits, no rest): it stays queued, the queue stops."""
        self._stop(f"{entry.campaign_name} item {entry.item_index} cannot start: {why}")
        self.publish("stopped", entry)

    # -- what the routes show --------------------------------------------------------------

    def public(self) -> dict[str, Any]:
        """The queue as GET /api/queue answers (QueuePublic)."""
        st = self.store.state()
        active = self.store.active()
        queued = self.store.entries(("queued",))
        return {"paused": st.paused, "stopped": st.stopped, "status": self.status, "allowed_by": st.allowed_by,
                "active": active.public() if active else None, "queued": [e.public() for e in queued],
                "eta_s": round(self._eta_s(active, queued), 3)}  # fmt: skip

    def _eta_s(self, active: Entry | None, queued: list[Entry]) -> float:
        """Wall seconds until the last queued entry ends: the plans and settles left, in the loop's
        time, at the loop's pace (so a campaign at --speed max says how long it really takes)."""
        loop_s = sum(float(e.item.plan.duration_s) + float(e.item.settle_s) for e in queued)
        client = self.services.link.peek()
        st = client.state() if client is not None else None
        if active is not None:
            left = float(active.item.plan.duration_s)
            if st is not None and st["plan_active"] and int(st["plan_run"]) == active.plan_run:
                left = max(0.0, float(st["plan_duration_s"]) - float(st["plan_t_s"]))
            loop_s += left
        return loop_s / self._pace.rate(float(st["speed"]) if st is not None else 1.0)
