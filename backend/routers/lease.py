"""The control lease: take, renew, release; who holds it."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException

from backend.deps import ServicesDep, TokenDep, lease_header
from backend.lease import QUEUE_HOLDER, LeaseHeldError
from backend.schemas import ERRORS, LeaseCreate, LeasePublic, LeaseStatus, Ok

router = APIRouter(prefix="/api/lease", tags=["lease"], responses=ERRORS)
LeaseHeader = Annotated[str | None, Depends(lease_header)]


@router.get("")
def lease_status(_: TokenDep, services: ServicesDep) -> LeaseStatus:
    cur = services.leases.current()
    if cur is None:
        return LeaseStatus(held=False)
    return LeaseStatus(held=True, holder=cur.holder, expires_s=round(cur.expires_s, 3))


@router.post("")
def take(body: LeaseCreate, _: TokenDep, services: ServicesDep, lease_id: LeaseHeader) -> LeasePublic:
    """Take the lease, or renew it (same holder or X-Lease); from another holder only with force."""
    if body.holder == QUEUE_HOLDER:
        raise HTTPException(status_code=422, detail=f"holder: {QUEUE_HOLDER!r} is the experiment queue's own name")
    try:
        lease, taken = services.leases.acquire(body.holder, body.force, lease_id)
    except LeaseHeldError as exc:
        raise HTTPException(status_code=409, detail=str(exc)) from None
    if taken is not None:
        services.audit.record(body.holder, "lease.takeover", {"from": taken.holder}, "applied", "forced")
        services.events.publish("lease", holder=body.holder, taken_from=taken.holder)
    elif lease_id != lease.lease_id:
        services.audit.record(body.holder, "lease.take", {}, "applied")
        services.events.publish("lease", holder=body.holder)
    return LeasePublic(lease_id=lease.lease_id, holder=lease.holder, expires_s=round(lease.expires_s, 3))


@router.delete("")
def release(_: TokenDep, services: ServicesDep, lease_id: LeaseHeader) -> Ok:
    held = services.leases.check(lease_id)
    if held is None or lease_id is None or not services.leases.release(lease_id):
        raise HTTPException(status_code=403, detail="X-Lease: not the current lease")
    services.audit.record(held.holder, "lease.release", {}, "applied")
    services.events.publish("lease", holder=None)
    return Ok(detail="released")
