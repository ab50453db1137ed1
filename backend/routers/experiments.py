"""Experiments run live: start a plan, follow it, abort it."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Path, status
from pydantic import ValidationError

from app.experiments.plans import PLAN_ADAPTER, Plan, check_plan_controller, runs_controller
from app.experiments.request import ExperimentCreate
from app.experiments.runfile import RUN_ID_PATTERN
from app.rt.client import Command, ControlClient
from app.rt.commands import Cmd
from app.rt.shm import run_doc
from backend.commands import audited
from backend.deps import ControlDep, JointDep, LeaseDep, ServicesDep, TokenDep
from backend.plans import prepare_plan, send_plan
from backend.schemas import ERRORS, ExperimentPublic, Ok

router = APIRouter(prefix="/api/experiments", tags=["experiments"], responses=ERRORS)

RunId = Path(pattern=RUN_ID_PATTERN, description="A run id, as POST /api/experiments returned it.")


def _plan_run(client: ControlClient, st: dict[str, float]) -> dict[str, Any] | None:
    """The runs-table entry of the running (or last) plan: the one the state names (plan_run).

    None before the first plan, and once 16 newer runs have taken its row.
    """
    seq = int(st["plan_run"])
    return client.seg.read_run(seq) if seq > 0 else None


def _plan_of(doc: dict[str, Any]) -> Plan | None:
    try:
        return PLAN_ADAPTER.validate_python(doc.get("plan"))
    except ValidationError:
        return None


def _current(client: ControlClient) -> ExperimentPublic:
    """The latest plan and how far it got: the time it reached (where an abort stopped it)."""
    st = client.state()
    info = _plan_run(client, st)
    if info is None:
        return ExperimentPublic(run_id=None, active=False, status="idle")
    doc = run_doc(info)
    active = bool(st["plan_active"]) and info["status"] == "running"
    duration = float(st["plan_duration_s"])
    # plan_t_s is the plan time of the plan's last tick; it stays there once the plan ends.
    t = duration if info["status"] == "completed" else min(float(st["plan_t_s"]), duration)
    return ExperimentPublic(
        run_id=doc.get("run_id"),
        active=active,
        status=info["status"],
        plan=_plan_of(doc),
        controller=doc.get("controller"),
        t_s=t,
        duration_s=duration,
        progress=min(1.0, t / duration) if duration > 0 else 0.0,
        joint=_joint_name(client, int(info.get("joint", 0))),
    )


def _joint_name(client: ControlClient, index: int) -> str:
    joints = client.seg.joints
    return joints[index] if 0 <= index < len(joints) else joints[0]


@router.post("", status_code=status.HTTP_202_ACCEPTED)
async def start(
    body: ExperimentCreate, lease: LeaseDep, services: ServicesDep, client: ControlDep, joint: JointDep
) -> ExperimentPublic:
    """Start a plan live on a joint (`?joint=`; the others hold) with a controller (and gains); 409
    while a run is in progress or tripped.

    Gains given here pass the same stability gate as PUT /api/controller/gains (on that joint's
    model in force): 409 with the analysis when unstable, unless force.
    """
    plan = body.plan
    try:
        check_plan_controller(plan, body.controller, live=True)
    except ValueError as exc:
        raise HTTPException(status_code=422, detail=str(exc)) from None
    if body.gains and not runs_controller(plan):
        raise HTTPException(status_code=422, detail=f"gains: {plan.kind} runs no controller; it takes none")
    request = body.model_dump(mode="json") | ({"joint": joint.name} if joint.index > 0 else {})
    start = await prepare_plan(services, client, lease.holder, "experiment", request, plan, body.controller,
                               body.gains, body.force, joint=joint.given)  # fmt: skip
    await send_plan(services, client, start)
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
    return Ok(detail=f"{run_id} aborted")
