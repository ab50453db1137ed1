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

from typing import Any

from fastapi.concurrency import run_in_threadpool

from app.analysis.gate import judge
from app.errors import json_safe
from app.experiments.plans import Plan
from app.rt.client import ControlClient
from backend.context import Services
from backend.control import all_gains
from backend.refusals import ConflictError, InvalidError
from backend.schemas import GateRefusal, StabilityPublic
from drivers.params import JointParams


def loop_model(client: ControlClient, joint: int = 0) -> JointParams:
    """A joint's controller-side model the control process runs on now (what the analysis judges with)."""
    return client.model_in_force(joint)[0]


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
    joint: int = 0,
) -> tuple[dict[str, Any], StabilityPublic | None]:
    """(the gains the loop will run, every key; the verdict) if they may go to the loop; else InvalidError
    (422) or ConflictError (409).

    422 (audited `invalid`) when a gain is unknown or out of its range; 409 (audited `refused`)
    with the analysis when the loop would be unstable or there is no verdict, unless force. With
    a plan, the loop judged is the one the plan runs (a torque step: the inner loop alone); with
    a model, the loop is judged on it (a calibration about to be put in force) instead of the loop's.
    `joint`: the rig's joint the gains are for (its index): its gains and its model in force.
    The judgement is app.analysis.gate's, the one `softarm queue add --check` runs offline.
    """
    _, every = all_gains(client, joint)
    judge_on = model if model is not None else loop_model(client, joint)
    try:  # numpy: off the event loop
        judged = await run_in_threadpool(judge, mode, every.get(mode, {}), overrides, judge_on, plan)
    except ValueError as exc:
        services.audit.record(who, action, request, "invalid", f"gains.{exc}")
        raise InvalidError(f"gains.{exc}") from None
    verdict = StabilityPublic.model_validate(json_safe(judged.verdict)) if judged.verdict else None
    if force or judged.refusal is None:
        return judged.gains, verdict
    services.audit.record(who, action, request, "refused", "no verdict" if verdict is None else "unstable")
    refusal = GateRefusal(message=judged.refusal, controller=mode, analysis=verdict)
    raise ConflictError(refusal.model_dump())
