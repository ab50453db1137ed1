"""The controller: mode, gains (checked by the stability analysis), analysis, set-point."""

from __future__ import annotations

import logging
from datetime import UTC, datetime
from typing import Any

from fastapi import APIRouter, HTTPException, Query
from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError

from app.analysis.summary import ANALYSIS_ERRORS, analyze, run_analysis
from app.control.gains import PRESETS, ControllerSpec, resolve
from app.control.laws import LAW_NAMES
from app.control.layout import Law
from app.errors import json_safe, one_line, validation_message
from app.rt.shm import SegmentError
from app.units import unit_of
from backend.commands import audited
from backend.control import active_preset, all_gains, joint_law
from backend.deps import JOINT_QUERY_HELP, ControlDep, JointDep, JointRef, LeaseDep, ServicesDep, TokenDep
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
def controller(_: TokenDep, client: ControlDep, joint: JointDep) -> ControllerPublic:
    """A joint's active controller, its gains, every controller's current gains, the presets."""
    active, every = all_gains(client, joint.index)
    mode = client.presets[active_preset(client, joint.index)]
    return ControllerPublic(mode=mode, law=LAW_NAMES[PRESETS[mode].law], gains=active, all_gains=every,
                            presets=_presets())  # fmt: skip


@router.put("/controller/mode")
async def set_mode(
    body: ModeUpdate, lease: LeaseDep, services: ServicesDep, client: ControlDep, joint: JointDep
) -> AppliedPublic:
    """Switch a joint's controller (bumpless); 409 while tripped or during a run."""
    ack = await audited(services, lease.holder, "mode", _on(body.model_dump(), joint), client,
                        lambda: client.controller_command(body.mode)._replace(joint=joint.index))  # fmt: skip
    services.events.publish("mode", mode=body.mode, who=lease.holder, **_named(joint))
    _, every = all_gains(client, joint.index)
    return AppliedPublic(applied=True, mode=body.mode, gains=every.get(body.mode, {}), applied_t_s=ack.t_s,
                         applied_utc=_utc(ack.wall_ns))  # fmt: skip


def _utc(wall_ns: int) -> str:
    return datetime.fromtimestamp(wall_ns / 1e9, UTC).isoformat()


def _named(joint: JointRef) -> dict[str, str]:
    """The joint as an audit record or event names it (nothing for the first: as before rigs)."""
    return {"joint": joint.name} if joint.index > 0 else {}


def _on(request: dict[str, Any], joint: JointRef) -> dict[str, Any]:
    return {**request, **_named(joint)}


@router.put("/controller/gains")
async def set_gains(
    body: GainsUpdate, lease: LeaseDep, services: ServicesDep, client: ControlDep, joint: JointDep
) -> AppliedPublic:
    """Retune a joint's controller. Unstable gains (Hurwitz / poles) are refused with 409 unless force:
    judged on that joint's model in force.

    The loop gets every key of the judged gains, not the request's overrides: what it applies is
    exactly what the gate judged, whatever another request changed meanwhile.
    """
    request = _on(body.model_dump(), joint)
    full, verdict = await stability_gate(services, client, lease.holder, "gains", request, body.mode, body.gains,
                                         body.force, joint=joint.index)  # fmt: skip
    ack = await audited(services, lease.holder, "gains", request, client,
                        lambda: client.gains_command(body.mode, full)._replace(joint=joint.index))  # fmt: skip
    services.events.publish("gains", mode=body.mode, gains=full, who=lease.holder, forced=body.force,
                            **_named(joint))  # fmt: skip
    return AppliedPublic(applied=True, mode=body.mode, gains=full, applied_t_s=ack.t_s, applied_utc=_utc(ack.wall_ns),
                         analysis=verdict)  # fmt: skip


def _analysis(mode: str, gains: dict[str, Any], model: JointParams) -> AnalysisPublic:
    return AnalysisPublic.model_validate(json_safe(run_analysis(analyze, mode, gains, model)))


@router.post("/analysis")
async def analysis(
    body: AnalysisRequest,
    _: TokenDep,
    services: ServicesDep,
    joint: str | None = Query(None, max_length=32, description=JOINT_QUERY_HELP),
) -> AnalysisPublic:
    """The analysis of any gains without applying them (the panel calls it while one types), on the
    model in force of a joint of the live rig (`?joint=`; the paper's when none runs).

    Valid values the numerics cannot analyse (no phase crossover, say) give 422 naming the
    fields the request changed.
    """
    client = services.link.peek()
    base = {}
    if client is not None:  # a calibration's, if in force
        try:
            base = client.model_in_force(client.seg.joint_index(joint))[0].model_dump()
        except SegmentError as exc:
            raise HTTPException(status_code=422, detail=str(exc)) from None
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
async def setpoint(
    body: SetpointUpdate, lease: LeaseDep, services: ServicesDep, client: ControlDep, joint: JointDep
) -> Ok:
    """A joint's angle within its limits, or a torque in torque mode."""
    if (body.angle_rad is None) == (body.torque_nm is None):
        raise HTTPException(status_code=422, detail="angle_rad or torque_nm: give exactly one")
    request = _on(body.model_dump(exclude_none=True), joint)
    if body.angle_rad is not None:
        limit = client.joint_limit_rad(joint.index) or 1.6
        if abs(body.angle_rad) > limit:
            raise HTTPException(status_code=422, detail=f"angle_rad: must lie within ±{limit:.3f} rad")
        angle = body.angle_rad
        await audited(services, lease.holder, "setpoint", request, client,
                      lambda: client.setpoint_command(angle)._replace(joint=joint.index), "angle_rad")  # fmt: skip
        return Ok(detail=f"reference {angle} rad")
    torque = float(body.torque_nm)  # type: ignore[arg-type]
    if joint_law(client, joint.index) != int(Law.TORQUE):
        raise HTTPException(status_code=409, detail="torque_nm: only in torque mode")
    await audited(services, lease.holder, "setpoint", request, client,
                  lambda: client.torque_command(torque)._replace(joint=joint.index), "torque_nm")  # fmt: skip
    return Ok(detail=f"torque reference {torque} N·m")
