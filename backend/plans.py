"""The one way a plan starts on the loop: judged, sent, audited, and (for a job) waited for until
its run is recorded. The experiment route, the queue and the calibration job all start theirs here.

Two steps, so a caller can check its own state between them with nothing awaited in between (the
queue marks its entry starting there): `prepare_plan` (the gate on the gains given, the run's id
and metadata, the command built: nothing sent) and `send_plan` (the command, audited: the loop's
refusal a `RefusedError` naming its cause).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from app.experiments.catalog import Catalog
from app.experiments.plans import PathPlan, Plan
from app.experiments.runfile import new_run_id
from app.rt.client import Ack, Command, ControlClient
from backend.commands import audited
from backend.context import Services
from backend.gate import stability_gate
from backend.refusals import ConflictError, InvalidError

RECORDER_WAIT_S = 30.0
"""How long a run may take to appear, written, in the catalog after its plan ended."""


@dataclass(frozen=True)
class PlanStart:
    """A plan ready to send: its run id, its command, and what the audit records of it."""

    run_id: str
    command: Command
    who: str
    action: str
    request: dict[str, Any]


async def prepare_plan(
    services: Services,
    client: ControlClient,
    who: str,
    action: str,
    request: dict[str, Any],
    plan: Plan,
    controller: str,
    gains: dict[str, Any] | None = None,
    force: bool = False,
    meta: dict[str, Any] | None = None,
    joint: int | None = None,
) -> PlanStart:
    """Judge the gains given (the stability gate: InvalidError or ConflictError, unless force) and build the
    plan's command with a new run id; nothing is sent. No gains: the loop runs the preset's own
    (each came through the gate). InvalidError when the plan does not fit this rig (its joint limits).
    `joint`: the rig's joint the plan targets (its index; None: the first, or a path's first): its
    gains, model and limits."""
    judged = None
    if isinstance(plan, PathPlan):  # the joints it drives are this rig's (before any gate judges on them)
        for k, name in enumerate(plan.joints):
            if name not in client.seg.joints:
                detail = f"plan.joints.{k}: no joint {name!r} here; the rig's joints: {', '.join(client.seg.joints)}"
                services.audit.record(who, action, request, "invalid", detail)
                raise InvalidError(detail)
    if gains:  # every key of what was judged: a change racing this one cannot mix in unjudged values
        driven = [client.seg.joint_index(n) for n in plan.joints if n in client.seg.joints] if isinstance(
            plan, PathPlan) else []  # fmt: skip
        first = joint if joint is not None else (driven[0] if driven else 0)
        judged, _ = await stability_gate(services, client, who, action, request, controller, gains, force, plan,
                                         joint=first)  # fmt: skip
        for j in driven:  # a path over several joints: the same vector on each one's model
            if j != first:
                await stability_gate(services, client, who, action, request, controller, judged, force, plan, joint=j)
    run_id = new_run_id()
    try:
        command = client.plan_command(plan, controller, judged, run_id=run_id, meta={"who": who, **(meta or {})},
                                      joint=joint)  # fmt: skip
    except ValueError as exc:  # the client's check against the rig: the plan's reference beyond its limits
        services.audit.record(who, action, request, "invalid", str(exc))
        raise InvalidError(str(exc)) from None
    return PlanStart(run_id, command, who, action, request)


async def send_plan(services: Services, client: ControlClient, start: PlanStart) -> Ack:
    """Send a prepared plan, audited; the loop's refusal is a RefusedError (ConflictError, InvalidError), no answer
    in time UnavailableError (the loop may still have taken it)."""
    return await audited(services, start.who, start.action, start.request, client, lambda: start.command)


async def wait_recorded(
    services: Services, run_id: str, aborted: Callable[[], bool] | None = None, what: str = "", poll_s: float = 0.1
) -> None:
    """Until the recorder has written run `run_id` (its catalog entry completed): ConflictError if it ended
    otherwise or is not recorded within RECORDER_WAIT_S. `aborted()` true stops the wait (its caller
    raises what an abort is to it): checked at every poll. `what` begins its refusals ("calibration: ")."""
    catalog = Catalog(services.settings.data_root)
    deadline = time.monotonic() + RECORDER_WAIT_S
    try:
        while time.monotonic() < deadline:
            if aborted is not None and aborted():
                return
            entry = catalog.get(run_id)
            if entry is not None and entry.status != "running":
                if entry.status != "completed":
                    raise ConflictError(f"{what}run {run_id} was {entry.status}")
                return
            await asyncio.sleep(poll_s)
    finally:
        catalog.close()
    why = "is a recorder running for this segment? softarm run starts one"
    raise ConflictError(f"{what}run {run_id} not recorded in {RECORDER_WAIT_S:g} s ({why})")
