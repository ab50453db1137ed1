"""The controller: mode, gains (checked by the stability analysis), analysis, set-point."""

from __future__ import annotations

import logging
from datetime import UTC, datetime
from typing import Any

from fastapi import APIRouter, HTTPException
from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError

from app.analysis.summary import ANALYSIS_ERRORS, analyze, run_analysis
from app.control.gains import PRESETS, ControllerSpec, resolve
from app.control.laws import LAW_NAMES
from app.control.layout import Law
from app.errors import json_safe, one_line, validation_message
from app.units import unit_of
from backend.commands import audited
from backend.control import all_gains
from backend.deps import ControlDep, LeaseDep, ServicesDep, TokenDep
from backend.gate import stability_gate
from backend.schemas import (
    ERRORS,
    AnalysisPublic,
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

log = logging.getLogger(__name__)
router = APIRouter(prefix="/api", tags=["controller"], responses=ERRORS)


def _preset(s: ControllerSpec) -> PresetPublic:
    defaults = s.validated_gains().model_dump()
    return PresetPublic(name=s.name, law=LAW_NAMES[s.law], description=s.description, defaults=defaults,
                        offered=list(s.offered), units={k: unit_of(k) for k in defaults})  # fmt: skip


def _presets() -> list[PresetPublic]:
    return [_preset(s) for s in PRESETS.values()]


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


@router.put("/controller/gains")
async def set_gains(body: GainsUpdate, lease: LeaseDep, services: ServicesDep, client: ControlDep) -> AppliedPublic:
    """Retune a controller. Unstable gains (Hurwitz / poles) are refused with 409 unless force.

    The loop gets every key of the judged gains, not the request's overrides: what it applies is
    exactly what the gate judged, whatever another request changed meanwhile.
    """
    request = body.model_dump()
    full, verdict = await stability_gate(services, client, lease.holder, "gains", request, body.mode, body.gains,
                                         body.force)  # fmt: skip
    ack = await audited(services, lease.holder, "gains", request, client,
                        lambda: client.gains_command(body.mode, full))  # fmt: skip
    services.events.publish("gains", mode=body.mode, gains=full, who=lease.holder, forced=body.force)
    return AppliedPublic(applied=True, mode=body.mode, gains=full, applied_t_s=ack.t_s, applied_utc=_utc(ack.wall_ns),
                         analysis=verdict)  # fmt: skip


def _analysis(mode: str, gains: dict[str, Any], model: JointParams) -> AnalysisPublic:
    return AnalysisPublic.model_validate(json_safe(run_analysis(analyze, mode, gains, model)))


@router.post("/analysis")
async def analysis(body: AnalysisRequest, _: TokenDep, services: ServicesDep) -> AnalysisPublic:
    """The analysis of any gains without applying them (the panel calls it while one types).

    Valid values the numerics cannot analyse (no phase crossover, say) give 422 naming the
    fields the request changed.
    """
    client = services.link.peek()
    base = client.model_in_force()[0].model_dump() if client is not None else {}  # a calibration's, if in force
    try:
        model = JointParams.model_validate({**base, **body.plant})
    except ValidationError as exc:
        raise HTTPException(status_code=422, detail=f"plant.{validation_message(exc)}") from None
    try:
        resolve(body.mode, body.gains)
    except ValueError as exc:
        raise HTTPException(status_code=422, detail=f"gains.{exc}") from None
    try:
        return await run_in_threadpool(_analysis, body.mode, body.gains, model)
    except ANALYSIS_ERRORS as exc:
        log.info("no analysis for %s: %r", body.model_dump(), exc)
        fields = [f"plant.{k}" for k in body.plant] + [f"gains.{k}" for k in body.gains]
        raise HTTPException(status_code=422, detail=f"{', '.join(fields) or 'mode'}: no analysis for these values "
                                                    f"of {body.mode} ({one_line(exc)})") from None  # fmt: skip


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
