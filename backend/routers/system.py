"""Health, the latest state, the e-stop and reset, the simulator's plant, the audit log."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Query

from app.rt.client import Command
from app.rt.commands import Cmd
from backend.commands import audited
from backend.deps import ControlDep, JointDep, LeaseDep, ServicesDep, StopperDep, TokenDep
from backend.schemas import (
    ERRORS,
    AuditEntry,
    HealthPublic,
    Ok,
    PlantUpdate,
    RigJointPublic,
    RigPublic,
    StatePublic,
)
from backend.status import health_of, state_of

router = APIRouter(prefix="/api", tags=["system"], responses=ERRORS)


@router.get("/health")
def health(_: TokenDep, services: ServicesDep) -> HealthPublic:
    """Whether the control process is alive, its heartbeat's age and the loop's timing."""
    return health_of(services.link)


@router.get("/state")
def state(_: TokenDep, client: ControlDep, joint: JointDep) -> StatePublic:
    """A joint's latest sample and its controller's status (the first joint's by default)."""
    out = state_of(client, joint.index)
    if out is None:
        raise HTTPException(status_code=503, detail="control process: no sample yet")
    return out


@router.post("/estop")
async def estop(actor: StopperDep, services: ServicesDep, client: ControlDep) -> Ok:
    """Emergency stop: needs the token, not the lease (anyone who can see can stop); audited as the
    caller (its lease's holder, else its X-Operator name)."""
    name = actor.who
    await audited(services, name, "estop", {}, client, lambda: Command(Cmd.ESTOP))
    services.events.publish("estop", who=name)
    return Ok(detail="tripped: the joint ramps to the safe state")


@router.post("/reset")
async def reset(lease: LeaseDep, services: ServicesDep, client: ControlDep) -> Ok:
    """Clear a latched trip; the controller stays off until switched on."""
    await audited(services, lease.holder, "reset", {}, client, lambda: Command(Cmd.RESET))
    return Ok(detail="reset: the controller is off")


@router.get("/rig")
def rig(_: TokenDep, client: ControlDep) -> RigPublic:
    """The live rig: its name (null: the testbed's one joint, no rig named), its joints in order with
    each one's limit as the loop holds it, and its description as its file says it (null: none)."""
    doc = client.seg.info.get("rig")
    states = client.joint_states()
    joints = [RigJointPublic(name=name, angle_limit_rad=st["angle_limit_rad"], dp_max_kgcm2=st["dp_max_kgcm2"])
              for name, st in zip(client.seg.joints, states, strict=True)]  # fmt: skip
    return RigPublic(name=doc.get("name") if isinstance(doc, dict) else None, joints=joints, description=doc)


@router.put("/plant")
async def plant(body: PlantUpdate, lease: LeaseDep, services: ServicesDep, client: ControlDep, joint: JointDep) -> Ok:
    """A simulated joint's load, PCU time constant and friction; 409 on the testbed."""
    if not client.seg.info.get("simulated"):
        services.audit.record(lease.holder, "plant", body.model_dump(), "refused", "only on the simulator")
        raise HTTPException(status_code=409, detail="plant: only the simulator's plant can be changed")
    request = body.model_dump(exclude_none=True) | ({"joint": joint.name} if joint.index > 0 else {})
    if body.load_kg is not None:
        load_kg = body.load_kg
        await audited(services, lease.holder, "plant.load", request, client,
                      lambda: client.load_command(load_kg)._replace(joint=joint.index), "load_kg")  # fmt: skip
    if body.T_C is not None or body.hysteresis is not None:
        await audited(services, lease.holder, "plant", request, client,
                      lambda: client.plant_command(T_C=body.T_C, hysteresis=body.hysteresis)._replace(
                          joint=joint.index))  # fmt: skip
    services.events.publish("plant", **request)
    return Ok(detail="plant updated")


@router.get("/audit")
def audit(_: TokenDep, services: ServicesDep, limit: int = Query(100, ge=1, le=10_000)) -> list[AuditEntry]:
    """Every command with who, when, what and the outcome, newest first."""
    return [AuditEntry(**e) for e in services.audit.list(limit=limit)]
