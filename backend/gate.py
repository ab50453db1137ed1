"""The stability gate: gains on their way to the loop pass the linear analysis first.

Every route that carries gains to the loop (PUT /api/controller/gains, POST /api/experiments)
calls `stability_gate`, so no route can bypass it. The gains judged are the ones the loop will
run: the controller's current gains (what the loop holds for that preset) with the request's
overrides, since the loop applies overrides on top of those. Unstable gains, or gains the
analysis finds no verdict for, are refused with 409 and the analysis unless the request says
`force`. Sweeps run on the simulator in a child process, never on the loop: they are not gated.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from fastapi import HTTPException
from fastapi.concurrency import run_in_threadpool

from app.analysis.summary import stability_of
from app.control.gains import PRESETS, resolve
from app.errors import one_line
from app.rt.client import ControlClient
from backend.control import all_gains
from backend.deps import Services
from backend.schemas import GateRefusal, StabilityPublic
from drivers.params import JointParams

log = logging.getLogger(__name__)

ANALYSIS_ERRORS = (ValueError, ArithmeticError, np.linalg.LinAlgError)
"""What the numerics may raise on a valid but extreme model: a 422 or a verdict, never a 500."""


def loop_model(client: ControlClient) -> JointParams:
    """The controller-side model the control process publishes (what the analysis judges with)."""
    return JointParams.model_validate(client.seg.info.get("model", {}))


def finite(obj: Any) -> Any:
    """JSON has no NaN or infinity: null instead (a verdict's infinite margin, say)."""
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite(v) for v in obj]
    return obj


def run_analysis(fn: Any, *args: Any) -> Any:
    """fn(*args) with numpy's overflow and invalid results as errors: no verdict, not a number to trust.

    (np.errstate is per thread, so this is safe in the thread pool; a division by zero stays an
    infinite margin.)
    """
    with np.errstate(over="raise", invalid="raise"):
        return fn(*args)


def _verdict(mode: str, gains: dict[str, Any], model: JointParams) -> tuple[StabilityPublic | None, str]:
    """(the verdict, "") or (None, why there is none); (None, "") for a law without a linear loop."""
    try:
        result = run_analysis(stability_of, PRESETS[mode].law, gains, model)
        return (StabilityPublic.model_validate(finite(result)) if result else None), ""
    except ANALYSIS_ERRORS as exc:  # pydantic's ValidationError is a ValueError too
        log.warning("no stability verdict for %s %s: %r", mode, gains, exc)
        return None, one_line(exc)


def _validated(mode: str, gains: dict[str, Any]) -> dict[str, Any]:
    """The preset's gains with these, validated; ValueError naming the field and what is allowed."""
    return resolve(mode, gains)[1].model_dump()


async def stability_gate(
    services: Services,
    client: ControlClient,
    who: str,
    action: str,
    request: dict[str, Any],
    mode: str,
    overrides: dict[str, Any],
    force: bool,
) -> tuple[dict[str, Any], StabilityPublic | None]:
    """(the gains the loop will run, the verdict) if they may go to the loop; else 422 or 409.

    422 (audited `invalid`) when a gain is unknown or out of its range; 409 (audited `refused`)
    with the analysis when the loop would be unstable or there is no verdict, unless force.
    """
    _, every = all_gains(client)
    try:
        full = _validated(mode, {**every.get(mode, {}), **overrides})
    except ValueError as exc:
        services.audit.record(who, action, request, "invalid", f"gains.{exc}")
        raise HTTPException(status_code=422, detail=f"gains.{exc}") from None
    verdict, why = await run_in_threadpool(_verdict, mode, full, loop_model(client))  # numpy: off the event loop
    if force:
        return full, verdict
    if why:
        message = f"gains: no stability verdict for these values ({why}); force to apply"
    elif verdict is not None and not verdict.stable:
        message = "gains: unstable by the analysis; force to apply"
    else:
        return full, verdict
    services.audit.record(who, action, request, "refused", "unstable" if not why else "no verdict")
    raise HTTPException(status_code=409, detail=GateRefusal(message=message, analysis=verdict).model_dump())
