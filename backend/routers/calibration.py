"""Calibration profiles (softarm identify --save) and the one in force in the control process."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Path, Query, status
from starlette.concurrency import run_in_threadpool

from app.experiments.runfile import RUN_ID_PATTERN
from app.ident.profiles import list_profiles, load_profile, profile_summary
from backend.calibration_job import IDLE
from backend.deps import ControlDep, JointDep, LeaseDep, ServicesDep, TokenDep
from backend.model_in_force import put_in_force, rig_model
from backend.schemas import (
    ERRORS,
    CalibrationFit,
    CalibrationInForce,
    CalibrationJobPublic,
    CalibrationProfilePublic,
    CalibrationSequenceCreate,
    CalibrationSet,
    CalibrationSummary,
    Ok,
)

router = APIRouter(prefix="/api", tags=["calibration"], responses=ERRORS)
ProfileId = Path(pattern=RUN_ID_PATTERN, description="A calibration profile's id.")


def _in_force(client: ControlDep, joint: int = 0) -> CalibrationInForce:
    model, calibration = client.model_in_force(joint)
    return CalibrationInForce(calibration=calibration, model=model.model_dump())


@router.get("/calibrations")
def calibrations(_: TokenDep, services: ServicesDep) -> list[CalibrationSummary]:
    """Every readable profile in the data directory, newest first."""
    return [CalibrationSummary.model_validate(profile_summary(p)) for p in list_profiles(services.settings.data_root)]


@router.get("/calibrations/{profile_id}")
def calibration_profile(_: TokenDep, services: ServicesDep, profile_id: str = ProfileId) -> CalibrationProfilePublic:
    """One profile whole: parameters with their intervals, fit figures, source runs, the model."""
    try:
        return CalibrationProfilePublic.of(load_profile(services.settings.data_root, profile_id, "profile_id"))
    except ValueError as exc:
        raise HTTPException(status_code=404, detail=str(exc)) from None


FIT_POINTS = 1500
"""Samples per trace in a fit's answer by default: a plot's worth (a 30 s run holds 60 000)."""


@router.get("/calibrations/{profile_id}/fit")
async def calibration_fit(
    _: TokenDep,
    services: ServicesDep,
    profile_id: str = ProfileId,
    points: int = Query(FIT_POINTS, ge=50, le=20_000, description="Samples per trace at most."),
) -> CalibrationFit:
    """The profile's model against each of its runs (fitting, then held out): the model simulated
    on the run's recorded Δp command, beside what the run measured, with each run's fit %."""
    from app.ident.response import decimated, profile_curves

    root = services.settings.data_root
    try:
        profile = load_profile(root, profile_id, "profile_id")
    except ValueError as exc:
        raise HTTPException(status_code=404, detail=str(exc)) from None
    curves, missing = await run_in_threadpool(profile_curves, root, profile)  # numpy and files: off the loop
    runs: list[dict[str, Any]] = [decimated(c, points) for c in curves]
    return CalibrationFit.model_validate({"profile_id": profile.id, "runs": runs, "missing": missing,
                                          "static_map": profile.static_map})  # fmt: skip


@router.get("/calibration")
def calibration(_: TokenDep, client: ControlDep, joint: JointDep) -> CalibrationInForce:
    """A joint's controller-side model the control process runs on now, and its profile."""
    return _in_force(client, joint.index)


@router.put("/calibration")
async def set_calibration(body: CalibrationSet, lease: LeaseDep, services: ServicesDep,
                          client: ControlDep, joint: JointDep) -> CalibrationInForce:  # fmt: skip
    """Put a profile's model in force on a joint (null: its rig's model, the paper's for the testbed):
    its controllers judged on it first (409 with the analysis unless force), then the loop takes it
    while no plan runs and the joint's active law does not run on the model (409 otherwise), and only
    with the joint's own geometry (422). Leased and audited."""
    if body.profile_id is None:
        model = rig_model(client, joint.index)
    else:
        try:
            model = load_profile(services.settings.data_root, body.profile_id, "profile_id").model
        except ValueError as exc:
            services.audit.record(lease.holder, "calibration", body.model_dump(mode="json"), "invalid", str(exc))
            raise HTTPException(status_code=422, detail=str(exc)) from None
    await put_in_force(services, client, lease.holder, body.profile_id, model, body.force, joint.index)
    return _in_force(client, joint.index)


@router.post("/calibration/sequence", status_code=status.HTTP_202_ACCEPTED)
async def start_sequence(body: CalibrationSequenceCreate, lease: LeaseDep, services: ServicesDep,
                         client: ControlDep, joint: JointDep) -> CalibrationJobPublic:  # fmt: skip
    """Run the identification sequence live on a joint (`?joint=`; the others hold: pcu-steps,
    multisine, static-ladder, a held-out multisine; `quick`: about 20 s), fit, save the profile and,
    with `apply`, put it in force on that joint. 409 while one runs or a plan is under way."""
    job = services.calibration.start(services, client, lease.holder, body.rig, body.apply, body.quick, joint.index)
    request = body.model_dump(mode="json") | ({"joint": joint.name} if joint.index else {})
    services.audit.record(lease.holder, "calibration.start", request, "applied")
    return CalibrationJobPublic.model_validate(job.public())


@router.get("/calibration/sequence")
def sequence_status(_: TokenDep, services: ServicesDep) -> CalibrationJobPublic:
    """The running (or last) sequence: its stage, progress, runs, and at the end the profile or the error."""
    job = services.calibration.current
    return CalibrationJobPublic.model_validate(job.public() if job is not None else IDLE)


@router.delete("/calibration/sequence")
async def abort_sequence(lease: LeaseDep, services: ServicesDep) -> Ok:
    """Abort the running sequence (its plan aborted, its runs kept, no profile)."""
    if not services.calibration.abort():
        raise HTTPException(status_code=409, detail="calibration: no sequence is running")
    services.audit.record(lease.holder, "calibration.abort", {}, "applied")
    return Ok(detail="calibration sequence aborting")
