"""Calibration profiles (softarm identify --save) and the one in force in the control process."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Path

from app.control.gains import PRESETS
from app.control.layout import Law
from app.experiments.runfile import RUN_ID_PATTERN
from app.ident.profiles import CalibrationProfile, list_profiles, load_profile, profile_summary
from backend.commands import audited
from backend.deps import ControlDep, LeaseDep, ServicesDep, TokenDep
from backend.gate import stability_gate
from backend.schemas import ERRORS, CalibrationInForce, CalibrationSet, CalibrationSummary
from drivers.params import JointParams

router = APIRouter(prefix="/api", tags=["calibration"], responses=ERRORS)
ProfileId = Path(pattern=RUN_ID_PATTERN, description="A calibration profile's id.")
JUDGED_ON_CHANGE = ("pi-mbpi",)
"""Besides the active controller, the presets judged on a model before it goes in force (the
model-based cascade, which an operator switches to after a calibration)."""


def _in_force(client: ControlDep) -> CalibrationInForce:
    model, calibration = client.model_in_force()
    return CalibrationInForce(calibration=calibration, model=model.model_dump())


@router.get("/calibrations")
def calibrations(_: TokenDep, services: ServicesDep) -> list[CalibrationSummary]:
    """Every readable profile in the data directory, newest first."""
    return [CalibrationSummary.model_validate(profile_summary(p)) for p in list_profiles(services.settings.data_root)]


@router.get("/calibrations/{profile_id}")
def calibration_profile(_: TokenDep, services: ServicesDep, profile_id: str = ProfileId) -> CalibrationProfile:
    """One profile whole: parameters with their intervals, fit figures, source runs, the model."""
    try:
        return load_profile(services.settings.data_root, profile_id, "profile_id")
    except ValueError as exc:
        raise HTTPException(status_code=404, detail=str(exc)) from None


@router.get("/calibration")
def calibration(_: TokenDep, client: ControlDep) -> CalibrationInForce:
    """The controller-side model the control process runs on now, and its profile."""
    return _in_force(client)


@router.put("/calibration")
async def set_calibration(body: CalibrationSet, lease: LeaseDep, services: ServicesDep,
                          client: ControlDep) -> CalibrationInForce:  # fmt: skip
    """Put a profile's model in force (null: the paper's): the controllers judged on it first (409
    with the analysis unless force), then the loop takes it while no plan runs and the active law
    does not run on the model (409 otherwise). Leased and audited."""
    request = body.model_dump(mode="json")
    if body.profile_id is None:
        model = JointParams()
    else:
        try:
            model = load_profile(services.settings.data_root, body.profile_id, "profile_id").model
        except ValueError as exc:
            services.audit.record(lease.holder, "calibration", request, "invalid", str(exc))
            raise HTTPException(status_code=422, detail=str(exc)) from None
    active = client.presets[int(client.state()["controller"])]
    for name in dict.fromkeys((active, *JUDGED_ON_CHANGE)):  # each once, in order
        if PRESETS[name].law != Law.OFF:
            await stability_gate(services, client, lease.holder, "calibration", request, name, {}, body.force,
                                 model=model)  # fmt: skip
    await audited(services, lease.holder, "calibration", request, client,
                  lambda: client.model_command(model, body.profile_id))  # fmt: skip
    services.events.publish("calibration", calibration=body.profile_id)
    return _in_force(client)
