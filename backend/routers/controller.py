"""The controller: mode, gains (checked by the stability analysis), analysis, set-point."""

from __future__ import annotations

import math
from datetime import UTC, datetime
from typing import Any

from fastapi import APIRouter, HTTPException
from fastapi.concurrency import run_in_threadpool

from app.analysis.summary import analyze, stability_of
from app.control.gains import PRESETS, resolve
from app.control.layout import LAW_NAMES, Law
from app.rt.client import ControlClient
from backend.commands import audited
from backend.control import all_gains
from backend.deps import ControlDep, LeaseDep, ServicesDep, TokenDep
from backend.schemas import (
    ERRORS,
    AnalysisRequest,
    AppliedPublic,
    ControllerPublic,
    GainsUpdate,
    ModeUpdate,
    Ok,
    PresetPublic,
    SetpointUpdate,
)
from drivers.params import JointParams

router = APIRouter(prefix="/api", tags=["controller"], responses=ERRORS)


def _model(client: ControlClient) -> JointParams:
    return JointParams.model_validate(client.seg.info.get("model", {}))


def _validated(mode: str, gains: dict[str, Any]) -> dict[str, Any]:
    """The preset's gains with the overrides, validated (422 naming the field)."""
    try:
        return resolve(mode, gains)[1].model_dump()
    except ValueError as exc:
        raise HTTPException(status_code=422, detail=str(exc)) from None


def _presets() -> list[PresetPublic]:
    return [
        PresetPublic(
            name=s.name, law=LAW_NAMES[s.law], description=s.description, defaults=s.validated_gains().model_dump()
        )
        for s in PRESETS.values()
    ]


@router.get("/controller")
def controller(_: TokenDep, client: ControlDep) -> ControllerPublic:
    """The active controller, its gains, every controller's current gains, the presets."""
    active, every = all_gains(client)
    mode = client.presets[int(client.state()["controller"])]
    return ControllerPublic(mode=mode, law=LAW_NAMES[PRESETS[mode].law], gains=active, all_gains=every,
                            presets=_presets())  # fmt: skip


@router.put("/controller/mode")
async def set_mode(body: ModeUpdate, lease: LeaseDep, services: ServicesDep, client: ControlDep) -> AppliedPublic:
    """Switch controller (bumpless); 409 while tripped or during a run."""
    ack = await audited(services, lease.holder, "mode", body.model_dump(), client,
                        lambda: client.controller_command(body.mode))  # fmt: skip
    services.events.publish("mode", mode=body.mode, who=lease.holder)
    _, every = all_gains(client)
    return AppliedPublic(applied=True, mode=body.mode, gains=every.get(body.mode, {}), applied_t_s=ack.t_s,
                         applied_utc=_utc(ack.wall_ns))  # fmt: skip


def _utc(wall_ns: int) -> str:
    return datetime.fromtimestamp(wall_ns / 1e9, UTC).isoformat()


def _stability(mode: str, gains: dict[str, Any], model: JointParams) -> dict[str, Any]:
    return stability_of(PRESETS[mode].law, gains, model)


@router.put("/controller/gains")
async def set_gains(body: GainsUpdate, lease: LeaseDep, services: ServicesDep, client: ControlDep) -> AppliedPublic:
    """Retune a controller. Unstable gains (Hurwitz / poles) are refused with 409 unless force."""
    full = _validated(body.mode, body.gains)
    analysis = await run_in_threadpool(_stability, body.mode, full, _model(client))  # numpy: off the event loop
    if analysis and not analysis.get("stable", True) and not body.force:
        services.audit.record(lease.holder, "gains", body.model_dump(), "refused", "unstable")
        raise HTTPException(status_code=409, detail={"message": "gains: unstable by the analysis; force to apply",
                                                     "analysis": analysis})  # fmt: skip
    ack = await audited(services, lease.holder, "gains", body.model_dump(), client,
                        lambda: client.gains_command(body.mode, body.gains))  # fmt: skip
    services.events.publish("gains", mode=body.mode, gains=full, who=lease.holder, forced=body.force)
    return AppliedPublic(applied=True, mode=body.mode, gains=full, applied_t_s=ack.t_s, applied_utc=_utc(ack.wall_ns),
                         analysis=analysis)  # fmt: skip


@router.post("/analysis")
async def analysis(body: AnalysisRequest, _: TokenDep, services: ServicesDep) -> dict[str, Any]:
    """The analysis of any gains without applying them (the panel calls it while one types)."""
    client = services.link.peek()
    base = client.seg.info.get("model", {}) if client is not None else {}
    try:
        model = JointParams.model_validate({**base, **body.plant})
    except ValueError as exc:
        raise HTTPException(status_code=422, detail=str(exc)) from None
    _validated(body.mode, body.gains)
    result = await run_in_threadpool(analyze, body.mode, body.gains, model)
    return _finite(result)


def _finite(obj: Any) -> Any:
    """JSON has no NaN or infinity: null instead."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


@router.put("/setpoint")
async def setpoint(body: SetpointUpdate, lease: LeaseDep, services: ServicesDep, client: ControlDep) -> Ok:
    """An angle within the joint limits, or a torque in torque mode."""
    if (body.angle_rad is None) == (body.torque_nm is None):
        raise HTTPException(status_code=422, detail="angle_rad or torque_nm: give exactly one")
    if body.angle_rad is not None:
        limit = float(client.seg.info.get("angle_limit_rad", 1.6))
        if abs(body.angle_rad) > limit:
            raise HTTPException(status_code=422, detail=f"angle_rad: must lie within ±{limit:.3f} rad")
        angle = body.angle_rad
        await audited(services, lease.holder, "setpoint", body.model_dump(exclude_none=True), client,
                      lambda: client.setpoint_command(angle), "angle_rad")  # fmt: skip
        return Ok(detail=f"reference {angle} rad")
    torque = float(body.torque_nm)  # type: ignore[arg-type]
    law = int(client.state()["law"])
    if law != int(Law.TORQUE):
        raise HTTPException(status_code=409, detail="torque_nm: only in torque mode")
    await audited(services, lease.holder, "setpoint", body.model_dump(exclude_none=True), client,
                  lambda: client.torque_command(torque), "torque_nm")  # fmt: skip
    return Ok(detail=f"torque reference {torque} N·m")
