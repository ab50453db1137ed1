"""The stability gate: gains on their way to the loop pass the linear analysis first.

Every route that carries gains to the loop (PUT /api/controller/gains, POST /api/experiments)
calls `stability_gate`, so no route can bypass it. The gains judged are the ones the loop will
run: the controller's current gains (what the loop holds for that preset) with the request's
overrides, every key of them, and the route sends exactly that vector to the loop (so two racing
requests each apply a vector that was judged, never a mix of both). Unstable gains, and gains of
a law that runs gains but gets no verdict from the analysis, are refused with 409 and the
analysis unless the request says `force`. Sweeps run on the simulator in a child process, never
on the loop: they are not gated.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import HTTPException
from fastapi.concurrency import run_in_threadpool

from app.analysis.summary import ANALYSIS_ERRORS, run_analysis, runs_gains, stability_of
from app.control.gains import PRESETS, resolve
from app.control.layout import Law
from app.errors import json_safe, one_line
from app.experiments.plans import Plan, plan_loop
from app.rt.client import ControlClient
from backend.control import all_gains
from backend.deps import Services
from backend.schemas import GateRefusal, StabilityPublic
from drivers.params import JointParams

log = logging.getLogger(__name__)


def loop_model(client: ControlClient) -> JointParams:
    """The controller-side model the control process runs on now (what the analysis judges with)."""
    return client.model_in_force()[0]


def _verdict(law: Law, gains: dict[str, Any], model: JointParams) -> tuple[StabilityPublic | None, str]:
    """(the verdict, "") or (None, why there is none); (None, "") for a law that runs no gains (off,
    the relay).

    An empty verdict for a law that runs gains is no verdict, not a pass: a law without an
    analysis must not reach the loop unjudged.
    """
    try:
        result = run_analysis(stability_of, law, gains, model)
        if result:
            return StabilityPublic.model_validate(json_safe(result)), ""
        return None, f"no analysis of the {law.name.lower()} law" if runs_gains(law) else ""
    except ANALYSIS_ERRORS as exc:  # pydantic's ValidationError is a ValueError too
        log.warning("no stability verdict for %s %s: %r", law.name.lower(), gains, exc)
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
    plan: Plan | None = None,
    model: JointParams | None = None,
) -> tuple[dict[str, Any], StabilityPublic | None]:
    """(the gains the loop will run, every key; the verdict) if they may go to the loop; else 422 or 409.

    422 (audited `invalid`) when a gain is unknown or out of its range; 409 (audited `refused`)
    with the analysis when the loop would be unstable or there is no verdict, unless force. With
    a plan, the loop judged is the one the plan runs (a torque step: the inner loop alone); with
    a model, the loop is judged on it (a calibration about to be put in force) instead of the loop's.
    """
    _, every = all_gains(client)
    try:
        full = _validated(mode, {**every.get(mode, {}), **overrides})
    except ValueError as exc:
        services.audit.record(who, action, request, "invalid", f"gains.{exc}")
        raise HTTPException(status_code=422, detail=f"gains.{exc}") from None
    law, judged = plan_loop(plan, PRESETS[mode].law, full) if plan is not None else (PRESETS[mode].law, full)
    judge_on = model if model is not None else loop_model(client)
    verdict, why = await run_in_threadpool(_verdict, law, judged, judge_on)  # numpy: off the event loop
    if force:
        return full, verdict
    if why:
        message = f"gains: no stability verdict for {mode} with these values ({why}); force to apply"
    elif verdict is not None and not verdict.stable:
        message = f"gains: {mode} unstable by the analysis; force to apply"
    else:
        return full, verdict
    services.audit.record(who, action, request, "refused", "unstable" if not why else "no verdict")
    refusal = GateRefusal(message=message, controller=mode, analysis=verdict)
    raise HTTPException(status_code=409, detail=refusal.model_dump())
