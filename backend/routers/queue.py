"""The experiment queue: campaigns added, paused, resumed, aborted, reordered; their history and results.

Who may act: anyone with the token while the lease is free or the queue's runner holds it (its
lease is nobody's), the holder of the current lease, and no one else, except that a pause and an
abort are never refused (like the e-stop: whoever sees a campaign go wrong can stop it). Every
change is audited with who made it (the lease's holder, else the X-Operator name) and is a
`queue` event. The runner (backend/queue.py) starts the entries; these routes only change what it reads.
"""

from __future__ import annotations

import asyncio
import math

from fastapi import APIRouter, HTTPException, Path, Query, status

from app.campaigns.model import Campaign, parse_campaign_text
from app.campaigns.store import FINISHED
from app.campaigns.summary import campaign_summary
from app.errors import one_line
from app.rt.trips import HOW_TO_RESET
from backend.deps import Actor, ActorDep, ServicesDep, StopperDep, TokenDep
from backend.gate import stability_gate
from backend.queue import QueueRunner, item_joint
from backend.refusals import RefusedError
from backend.schemas import (
    ERRORS,
    CampaignAdded,
    CampaignChecked,
    CampaignFile,
    CampaignListed,
    CampaignSummary,
    QueueEntryPublic,
    QueueMove,
    QueuePublic,
)

router = APIRouter(prefix="/api/queue", tags=["queue"], responses=ERRORS)
EntryId = Path(ge=1, le=2**62, description="An entry id, as GET /api/queue lists it.")
CampaignId = Path(pattern=r"^C[0-9]{8}T[0-9]{6}Z-[0-9a-f]{8}$", description="A campaign id (C<time>-<hex>).")


def _runner(services: ServicesDep) -> QueueRunner:
    runner = services.queue
    if runner is None:
        raise HTTPException(status_code=503, detail="queue: this server runs no queue")
    return runner


def _public(services: ServicesDep) -> QueuePublic:
    return QueuePublic.model_validate(_runner(services).public())


@router.get("")
def queue(_: TokenDep, services: ServicesDep) -> QueuePublic:
    """Whether the queue runs, what it waits for, the active entry and the queued ones in order."""
    return _public(services)


@router.post("", status_code=status.HTTP_201_CREATED)
async def add(body: Campaign, actor: ActorDep, services: ServicesDep) -> CampaignAdded:
    """Queue a campaign (every item × repeat) after what is queued. Refused whole, nothing queued,
    when an item's gains are unstable by the analysis (409 naming the item) unless its `force`,
    or while another operator holds the lease (409)."""
    return await _add(services, actor, body)


@router.post("/file", status_code=status.HTTP_201_CREATED)
async def add_file(body: CampaignFile, actor: ActorDep, services: ServicesDep) -> CampaignAdded:
    """Queue a campaign file's text (YAML or JSON, as `softarm queue add` reads it): the panel's
    file picker. 422 with one line naming the file's problem or items.N.field; nothing queued."""
    try:
        campaign = parse_campaign_text(body.text, body.filename, json_only=body.filename.lower().endswith(".json"))
    except ValueError as exc:
        raise HTTPException(status_code=422, detail=str(exc)) from None
    return await _add(services, actor, campaign)


@router.post("/check")
async def check(body: Campaign, actor: StopperDep, services: ServicesDep) -> CampaignChecked:
    """Check a campaign exactly as POST /api/queue does (this rig's limits and controllers, every item's
    gains through the stability gate on the model in force) and queue nothing: `softarm queue add
    --check`. 422 or 409 naming items.N.field, as adding it would; no lease needed (nothing moves)."""
    _runner(services)
    await _checked(services, actor.who, body, "queue.check")
    return CampaignChecked(name=body.name, items=len(body.items), runs=sum(i.repeat for i in body.items))


async def _checked(services: ServicesDep, holder: str, body: Campaign, action: str) -> None:
    """Every check of adding `body` but the lease's: a refusal (HTTPException, or the gate's
    RefusedError) naming items.N.field."""
    client = services.link.peek()
    request = body.model_dump(mode="json")
    for i, item in enumerate(body.items):
        joint = 0
        if client is not None and client.seg.writer_alive(1.0):  # this rig's joints, limits and controllers, now
            try:
                joint = item_joint(client, item)
            except RefusedError as exc:
                raise HTTPException(status_code=422, detail=f"items.{i}.{exc.text()}") from None
            limit = client.joint_limit_rad(joint) or math.pi
            if abs(item.rest_rad) > limit:
                raise HTTPException(status_code=422, detail=f"items.{i}.rest_rad: within ±{limit:.3f} rad on this rig")
            try:
                client.plan_command(item.plan, item.controller, None, joint=joint if item.joint is not None else None)
            except ValueError as exc:
                raise HTTPException(status_code=422, detail=f"items.{i}.{one_line(exc)}") from None
        if not item.gains:
            continue
        if client is None:
            raise HTTPException(
                status_code=503, detail="queue: the control process is down; its gains cannot be judged"
            )
        try:
            await stability_gate(services, client, holder, action, request, item.controller, item.gains,
                                 item.force, item.plan, joint=joint)  # fmt: skip
        except RefusedError as exc:  # the same refusal, naming the item
            detail = exc.detail
            if isinstance(detail, dict):
                detail = {**detail, "message": f"items.{i}.{detail.get('message', '')}"}
            else:
                detail = f"items.{i}.{detail}"
            raise type(exc)(detail) from None


async def _add(services: ServicesDep, actor: Actor, body: Campaign) -> CampaignAdded:
    runner = _runner(services)
    actor.require_lease_free()
    holder = actor.who
    await _checked(services, holder, body, "queue.add")
    actor.require_lease_free(services.leases)  # as it stands after the gate's awaits
    campaign_id, entries = await asyncio.to_thread(runner.store.add, body, holder)  # 10 000 rows: off the loop
    runner.store.set_state(allowed_by=holder)
    runner.allow(actor.lease.lease_id if actor.lease is not None else None)
    added = {"campaign_id": campaign_id, "name": body.name, "entries": len(entries)}
    services.audit.record(holder, "queue.add", added, "applied")
    runner.publish("added", campaign_id=campaign_id)
    return CampaignAdded(
        campaign_id=campaign_id, entries=[QueueEntryPublic.model_validate(e.public()) for e in entries]
    )


@router.post("/pause")
def pause(actor: StopperDep, services: ServicesDep) -> QueuePublic:
    """Start no new entry (the running one finishes). Never refused for the lease."""
    runner = _runner(services)
    runner.store.set_state(paused=True)
    services.audit.record(actor.who, "queue.pause", {}, "applied")
    runner.publish("paused")
    return _public(services)


@router.post("/resume")
def resume(actor: ActorDep, services: ServicesDep) -> QueuePublic:
    """Go on with the next entry: clears a pause and a latched stop; 409 while the loop is tripped
    (naming the trip) or another operator holds the lease."""
    runner = _runner(services)
    actor.require_lease_free()
    client = services.link.peek()
    trip = client.trip() if client is not None and client.seg.writer_alive(1.0) else None
    if trip is not None:
        raise HTTPException(status_code=409, detail=f"queue: the loop is tripped ({trip.sentence()}); "
                                                    f"{HOW_TO_RESET}, then resume")  # fmt: skip
    was = runner.store.state()
    runner.store.set_state(paused=False, stopped=None, allowed_by=actor.who)
    runner.allow(actor.lease.lease_id if actor.lease is not None else None)
    services.audit.record(actor.who, "queue.resume", {"stopped": was.stopped, "paused": was.paused}, "applied")
    runner.publish("resumed")
    return _public(services)


@router.post("/abort")
def abort(actor: StopperDep, services: ServicesDep) -> QueuePublic:
    """Abort the running entry's run (kept, marked aborted); the queue stops until resumed. Never
    refused for the lease: like the e-stop, whoever can see may stop."""
    runner = _runner(services)
    entry = runner.request_abort(f"aborted by {actor.who}")
    if entry is None:
        raise HTTPException(status_code=409, detail="queue: no entry is running")
    services.audit.record(actor.who, "queue.abort", {"entry_id": entry.entry_id, "run_id": entry.run_id}, "applied")
    runner.publish("aborting", entry)
    return _public(services)


@router.post("/clear")
def clear(actor: ActorDep, services: ServicesDep) -> QueuePublic:
    """Remove every queued entry (kept in the history as removed); the running one goes on."""
    runner = _runner(services)
    actor.require_lease_free()
    n = runner.store.clear()
    services.audit.record(actor.who, "queue.clear", {"removed": n}, "applied")
    runner.publish("cleared", removed=n)
    return _public(services)


@router.delete("/entries/{entry_id}")
def remove(actor: ActorDep, services: ServicesDep, entry_id: int = EntryId) -> QueuePublic:
    """Take a queued entry out; 404 for none, 409 for one not queued (running or finished)."""
    runner = _runner(services)
    entry = runner.store.get(entry_id)
    if entry is None:
        raise HTTPException(status_code=404, detail=f"entry_id: no entry {entry_id}")
    actor.require_lease_free()
    if not runner.store.remove(entry_id):
        raise HTTPException(status_code=409, detail=f"entry_id: entry {entry_id} is {entry.status}, not queued")
    services.audit.record(actor.who, "queue.remove", {"entry_id": entry_id}, "applied")
    runner.publish("removed", runner.store.get(entry_id))
    return _public(services)


@router.put("/entries/{entry_id}")
def move(body: QueueMove, actor: ActorDep, services: ServicesDep, entry_id: int = EntryId) -> QueuePublic:
    """Move a queued entry to `index` among the queued (0: next)."""
    runner = _runner(services)
    entry = runner.store.get(entry_id)
    if entry is None:
        raise HTTPException(status_code=404, detail=f"entry_id: no entry {entry_id}")
    actor.require_lease_free()
    if not runner.store.move(entry_id, body.index):
        raise HTTPException(status_code=409, detail=f"entry_id: entry {entry_id} is {entry.status}, not queued")
    services.audit.record(actor.who, "queue.move", {"entry_id": entry_id, "index": body.index}, "applied")
    runner.publish("moved", runner.store.get(entry_id))
    return _public(services)


@router.get("/history")
def history(
    _: TokenDep,
    services: ServicesDep,
    campaign: str | None = Query(None, max_length=64, description="Only this campaign's entries."),
    limit: int = Query(200, ge=1, le=100_000),
) -> list[QueueEntryPublic]:
    """Finished entries, newest first: completed, aborted, failed, removed."""
    runner = _runner(services)
    done = runner.store.entries(FINISHED, campaign_id=campaign,
                                newest_first=True, limit=limit)  # fmt: skip
    return [QueueEntryPublic.model_validate(e.public()) for e in done]


@router.get("/campaigns")
def campaigns(_: TokenDep, services: ServicesDep) -> list[CampaignListed]:
    """Every campaign added, newest first, its entries counted by status."""
    return [CampaignListed.model_validate(c) for c in _runner(services).store.campaigns()]


@router.get("/campaigns/{campaign_id}")
def campaign(_: TokenDep, services: ServicesDep, campaign_id: str = CampaignId) -> CampaignSummary:
    """A campaign's results: each item's runs and each headline metric over its completed repeats."""
    runner = _runner(services)
    summary = campaign_summary(runner.store, runner.catalog, campaign_id)
    if summary is None:
        raise HTTPException(status_code=404, detail=f"campaign_id: no campaign {campaign_id!r}")
    return CampaignSummary.model_validate(summary)
