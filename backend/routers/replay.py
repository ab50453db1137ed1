"""The 3D view's replay of a recorded run: GET the transport, PUT to start/seek/pause, DELETE for live.

The view is shared by every browser (see backend/replay.py): each change is a `replay` event
(published by the transport itself), which the viewer process and every panel follow. No
lease: a replay moves no joint.
"""

from __future__ import annotations

from fastapi import APIRouter, HTTPException

from app.experiments.catalog import Catalog
from backend.deps import ServicesDep, TokenDep
from backend.replay import ReplayRequest, ReplayState
from backend.schemas import ERRORS

router = APIRouter(prefix="/api/viewer/replay", tags=["viewer"], responses=ERRORS)


@router.get("")
def replay_state(_: TokenDep, services: ServicesDep) -> ReplayState:
    """What the 3D view shows: live, or a run at a time."""
    return services.replay.state()


@router.put("")
def replay_set(body: ReplayRequest, _: TokenDep, services: ServicesDep) -> ReplayState:
    """Replay a run in the 3D view (start, seek, play/pause, speed): 404 for no such run (or its file
    gone), 409 for one without signals (a sweep's point, one still being recorded) or while the
    loop is tripped (the view must show the live joint in its fault)."""
    client = services.link.peek()
    trip = client.trip() if client is not None and client.seg.writer_alive(1.0) else None
    if trip is not None:
        raise HTTPException(
            status_code=409,
            detail=f"run_id: the loop is tripped ({trip.sentence()}); the 3D view shows it live until reset",
        )
    entry = Catalog(services.settings.data_root).get(body.run_id)
    if entry is None:
        raise HTTPException(status_code=404, detail=f"run_id: no run {body.run_id!r}")
    if entry.meta.sweep_id:
        raise HTTPException(status_code=409, detail=f"run_id: {body.run_id} is a sweep's point (no signals to replay)")
    if entry.status == "running":
        raise HTTPException(status_code=409, detail=f"run_id: {body.run_id} is still being recorded")
    if not entry.path.is_file():
        raise HTTPException(status_code=404, detail=f"run_id: the file of run {body.run_id} is missing")
    if not entry.duration_s:
        raise HTTPException(status_code=409, detail=f"run_id: run {body.run_id} holds no samples")
    return services.replay.set(body, float(entry.duration_s))


@router.delete("")
def replay_stop(_: TokenDep, services: ServicesDep) -> ReplayState:
    """Back to the live joint."""
    services.replay.stop()
    return services.replay.state()
