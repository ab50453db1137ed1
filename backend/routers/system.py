"""Health, the latest state, the e-stop and reset, the simulator's plant, the audit log."""

from __future__ import annotations

import math
from importlib import metadata

import numpy as np
from fastapi import APIRouter, HTTPException, Query

from app.channels import CH
from app.control.layout import LAW_NAMES, Law
from app.rt.client import Command
from app.rt.commands import Cmd
from backend.commands import audited
from backend.deps import ControlDep, LeaseDep, ServicesDep, TokenDep
from backend.schemas import ERRORS, AuditEntry, EstimatePublic, HealthPublic, Ok, PlantUpdate, StatePublic, Trip

router = APIRouter(prefix="/api", tags=["system"], responses=ERRORS)


def _version() -> str:
    try:
        return metadata.version("softarm")
    except metadata.PackageNotFoundError:
        return "unknown"


@router.get("/health")
def health(_: TokenDep, services: ServicesDep) -> HealthPublic:
    """Whether the control process is alive, its heartbeat's age and the loop's timing."""
    client = services.link.peek()
    if client is None:
        return HealthPublic(status="down", version=_version(), control_alive=False, control_pid=None,
                            heartbeat_age_s=None, driver=None, simulated=None)  # fmt: skip
    alive = client.seg.writer_alive(1.0)
    stats = client.stats()
    timing = {k: v for k, v in stats.items() if k != "seq"}
    return HealthPublic(
        status="ok" if alive else "degraded",
        version=_version(),
        control_alive=alive,
        control_pid=client.seg.writer_pid,
        heartbeat_age_s=round(client.seg.heartbeat_age_s(), 4),
        driver=client.seg.info.get("driver"),
        simulated=client.seg.info.get("simulated"),
        angle_limit_rad=client.seg.info.get("angle_limit_rad"),
        timing=timing,
    )


@router.get("/state")
def state(_: TokenDep, client: ControlDep) -> StatePublic:
    """The latest sample and the controller's status."""
    st = client.state()
    row = client.seg.latest()
    if row is None:
        raise HTTPException(status_code=503, detail="control process: no sample yet")
    presets = client.presets
    fault = int(st["fault"])
    return StatePublic(
        t_s=float(row[CH["t_s"]]),
        mode=presets[int(st["controller"])],
        law=LAW_NAMES.get(Law(int(st["law"])), "unknown"),
        angle_rad=float(row[CH["angle_rad"]]),
        velocity_rad_s=float(row[CH["velocity_rad_s"]]),
        reference_rad=float(row[CH["reference_rad"]]),
        dp_cmd_kgcm2=float(row[CH["dp_cmd_kgcm2"]]),
        p1_kgcm2=float(row[CH["p1_kgcm2"]]),
        p2_kgcm2=float(row[CH["p2_kgcm2"]]),
        torque_est_nm=float(row[CH["torque_est_nm"]]),
        torque_meas_nm=float(row[CH["torque_meas_nm"]]),
        torque_ref_nm=float(row[CH["torque_ref_nm"]]),
        inertia_kgm2=float(row[CH["inertia_kgm2"]]),
        load_kg=st["load_kg"],
        trip=Trip(cause=client.fault_name(fault), t_s=st["fault_t_s"]) if fault else None,
        plan_active=bool(st["plan_active"]),
        estimate=_estimate(client, row, st["adapt_updates"]),
    )


def _estimate(client: ControlDep, row: np.ndarray, updates: float) -> EstimatePublic | None:
    """The adaptive law's estimate from the latest sample (None under another law: NaN there)."""
    ratio = float(row[CH["adapt_A_ratio"]])
    if not math.isfinite(ratio):
        return None
    model, _ = client.model_in_force()
    return EstimatePublic(A_ratio=ratio, A_r2_nm_per_rad=ratio * model.stiffness_nm_per_rad,
                          model_A_r2_nm_per_rad=model.stiffness_nm_per_rad,
                          friction_nm=float(row[CH["adapt_friction_nm"]]),
                          updates=int(updates) if math.isfinite(updates) else 0)  # fmt: skip


@router.post("/estop")
async def estop(who: TokenDep, services: ServicesDep, client: ControlDep) -> Ok:
    """Emergency stop: needs the token, not the lease (anyone who can see can stop)."""
    lease = services.leases.current()
    name = lease.holder if lease is not None else f"token ({who})"
    await audited(services, name, "estop", {}, client, lambda: Command(Cmd.ESTOP))
    services.events.publish("estop", who=name)
    return Ok(detail="tripped: the joint ramps to the safe state")


@router.post("/reset")
async def reset(lease: LeaseDep, services: ServicesDep, client: ControlDep) -> Ok:
    """Clear a latched trip; the controller stays off until switched on."""
    await audited(services, lease.holder, "reset", {}, client, lambda: Command(Cmd.RESET))
    return Ok(detail="reset: the controller is off")


@router.put("/plant")
async def plant(body: PlantUpdate, lease: LeaseDep, services: ServicesDep, client: ControlDep) -> Ok:
    """The simulator's load, PCU time constant and friction; 409 on the testbed."""
    if not client.seg.info.get("simulated"):
        services.audit.record(lease.holder, "plant", body.model_dump(), "refused", "only on the simulator")
        raise HTTPException(status_code=409, detail="plant: only the simulator's plant can be changed")
    request = body.model_dump(exclude_none=True)
    if body.load_kg is not None:
        load_kg = body.load_kg
        await audited(services, lease.holder, "plant.load", request, client, lambda: client.load_command(load_kg),
                      "load_kg")  # fmt: skip
    if body.T_C is not None or body.hysteresis is not None:
        await audited(services, lease.holder, "plant", request, client,
                      lambda: client.plant_command(T_C=body.T_C, hysteresis=body.hysteresis))  # fmt: skip
    services.events.publish("plant", **request)
    return Ok(detail="plant updated")


@router.get("/audit")
def audit(_: TokenDep, services: ServicesDep, limit: int = Query(100, ge=1, le=10_000)) -> list[AuditEntry]:
    """Every command with who, when, what and the outcome, newest first."""
    return [AuditEntry(**e) for e in services.audit.list(limit=limit)]
