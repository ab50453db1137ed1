"""Experiments run live: start a plan, follow it, abort it."""

from __future__ import annotations

import json

from fastapi import APIRouter, HTTPException, Path, status

from app.control.gains import PRESETS
from app.experiments.plans import CriticalGainPlan, parse_plan
from app.experiments.runfile import RUN_ID_PATTERN, new_run_id
from app.rt.client import Command, ControlClient
from app.rt.commands import Cmd
from backend.commands import audited
from backend.deps import ControlDep, LeaseDep, ServicesDep, TokenDep
from backend.schemas import ERRORS, ExperimentCreate, ExperimentPublic, Ok

router = APIRouter(prefix="/api/experiments", tags=["experiments"], responses=ERRORS)

RunId = Path(pattern=RUN_ID_PATTERN, description="A run id, as POST /api/experiments returned it.")


def _current(client: ControlClient) -> ExperimentPublic:
    st = client.state()
    info = client.seg.read_run(int(st["plan_run"])) if "plan_run" in st else None
    if info is None:
        for seq in range(int(st["run_seq"]), max(0, int(st["run_seq"]) - 16), -1):
            cand = client.seg.read_run(seq)
            if cand is not None and cand["kind"] == "plan":
                info = cand
                break
    if info is None:
        return ExperimentPublic(run_id=None, active=False, status="idle")
    doc = json.loads(info["doc"]) if info["doc"] else {}
    active = bool(st["plan_active"]) and info["status"] == "running"
    duration = float(st["plan_duration_s"]) if active else float(doc.get("plan", {}).get("duration_s", 0.0))
    t = float(st["plan_t_s"]) if active else duration
    return ExperimentPublic(
        run_id=doc.get("run_id"),
        active=active,
        status=info["status"],
        plan=doc.get("plan"),
        controller=doc.get("controller"),
        t_s=t,
        duration_s=duration,
        progress=min(1.0, t / duration) if duration > 0 else 0.0,
    )


@router.post("", status_code=status.HTTP_202_ACCEPTED)
async def start(body: ExperimentCreate, lease: LeaseDep, services: ServicesDep, client: ControlDep) -> ExperimentPublic:
    """Start a plan live with a controller (and gains); 409 while a run is in progress or tripped."""
    try:
        plan = parse_plan(body.plan)
    except ValueError as exc:
        raise HTTPException(status_code=422, detail=f"plan.{exc}") from None
    if isinstance(plan, CriticalGainPlan):
        raise HTTPException(status_code=422, detail="plan.kind: critical-gain runs headless only (softarm experiment)")
    if PRESETS[body.controller].law.name == "OFF":
        raise HTTPException(status_code=422, detail="controller: a plan needs a controller, not off")
    run_id = new_run_id()
    request = body.model_dump()
    await audited(services, lease.holder, "experiment", request, client,
                  lambda: client.plan_command(plan, body.controller, body.gains, run_id=run_id,
                                              meta={"who": lease.holder}))  # fmt: skip
    services.events.publish("run_started", run_id=run_id, plan=plan.kind, controller=body.controller)
    return _current(client)


@router.get("/current")
def current(_: TokenDep, client: ControlDep) -> ExperimentPublic:
    """The running (or last) live experiment and its progress."""
    return _current(client)


@router.post("/{run_id}/abort")
async def abort(lease: LeaseDep, services: ServicesDep, client: ControlDep, run_id: str = RunId) -> Ok:
    """Abort the running experiment (the run is kept, marked aborted)."""
    cur = _current(client)
    if not cur.active or cur.run_id != run_id:
        raise HTTPException(status_code=409, detail=f"run_id: {run_id} is not the running experiment")
    await audited(services, lease.holder, "abort", {"run_id": run_id}, client, lambda: Command(Cmd.ABORT))
    services.events.publish("run_finished", run_id=run_id, status="aborted")
    return Ok(detail=f"{run_id} aborted")
