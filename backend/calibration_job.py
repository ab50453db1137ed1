"""The identification sequence run by the server, for the panel and `softarm calibrate`.

One job at a time: each stage's plan goes to the loop through the same audited command path
as POST /api/experiments (for the lease holder who started it), the job waits for the plan to
end and for the recorder to write its run, then fits the model in a worker thread, saves the
profile and, when asked, puts it in force through the same gate as PUT /api/calibration.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from dataclasses import dataclass, field
from typing import Any

from starlette.concurrency import run_in_threadpool

from app.errors import one_line
from app.ident.sequence import Stage, sequence
from app.rt.client import Command, ControlClient
from app.rt.commands import Cmd
from app.rt.shm import PlanStatus
from app.rt.trips import HOW_TO_RESET
from backend.context import Services
from backend.model_in_force import put_in_force
from backend.plans import prepare_plan, send_plan, wait_recorded
from backend.refusals import ConflictError, RefusedError
from backend.schemas import param_units

log = logging.getLogger(__name__)

POLL_S = 0.05


class SequenceAbortedError(Exception):
    """The operator aborted the sequence."""


@dataclass
class CalibrationJob:
    """Where a sequence is: the stage, the runs so far, and at the end the profile or the error."""

    holder: str
    rig: str
    apply: bool
    quick: bool
    stages: tuple[Stage, ...]
    joint: int = 0  # the rig's joint it calibrates (its index; the others hold)
    joint_name: str = ""
    status: str = "running"
    stage: str = ""
    step: int = 0
    progress: float = 0.0
    run_ids: list[str] = field(default_factory=list)
    profile_id: str | None = None
    result: dict[str, Any] | None = None
    error: str | None = None
    applied: bool = False
    started_s: float = field(default_factory=time.monotonic)
    abort_requested: bool = False
    task: asyncio.Task[None] | None = None

    def public(self) -> dict[str, Any]:
        return {"status": self.status, "stage": self.stage, "step": self.step, "steps": len(self.stages) + 1,
                "progress": round(self.progress, 4), "run_ids": list(self.run_ids), "profile_id": self.profile_id,
                "result": self.result, "error": self.error, "applied": self.applied, "rig": self.rig,
                "quick": self.quick, "holder": self.holder, "joint": self.joint_name}  # fmt: skip


IDLE = {"status": "idle", "stage": "", "step": 0, "steps": 0, "progress": 0.0, "run_ids": [], "profile_id": None,
        "result": None, "error": None, "applied": False, "rig": "", "quick": False, "holder": None,
        "joint": ""}  # fmt: skip


class CalibrationJobs:
    """The one sequence this server runs (or ran last)."""

    def __init__(self) -> None:
        self.current: CalibrationJob | None = None

    def running(self) -> bool:
        return self.current is not None and self.current.status == "running"

    def start(self, services: Services, client: ControlClient, holder: str, rig: str, apply: bool,
              quick: bool, joint: int = 0) -> CalibrationJob:  # fmt: skip
        """Start the sequence on a joint of the rig (its index; the others hold); 409 while one runs or
        a plan is under way."""
        if self.running():
            raise ConflictError("calibration: a sequence is running; abort it first")
        if client.state()["plan_active"]:
            raise ConflictError("calibration: a plan is running")
        trip = client.trip()
        if trip is not None:  # refused now, not accepted and failed at its first plan
            raise ConflictError(f"calibration: tripped ({trip.sentence()}); {HOW_TO_RESET}")
        job = CalibrationJob(holder, rig, apply, quick, sequence(quick), joint, client.seg.joints[joint])
        self.current = job
        job.task = asyncio.get_running_loop().create_task(self._run(services, client, job))
        return job

    def abort(self) -> bool:
        """Ask the running sequence to stop (its plan is aborted, its runs kept); False if none runs."""
        if not self.running():
            return False
        assert self.current is not None
        self.current.abort_requested = True
        return True

    async def close(self) -> None:
        """Server shutdown: stop a running sequence."""
        job = self.current
        if job is not None and job.task is not None and not job.task.done():
            job.abort_requested = True
            with contextlib.suppress(Exception):  # it ends the plan and reports itself
                await asyncio.wait_for(job.task, timeout=5.0)

    async def _run(self, services: Services, client: ControlClient, job: CalibrationJob) -> None:
        fit_ids: list[str] = []
        held_out: list[str] = []
        total_s = sum(s.plan.duration_s for s in job.stages)
        done_s = 0.0
        try:
            for i, stage in enumerate(job.stages):
                job.stage, job.step = stage.name, i + 1
                request = {"stage": stage.name, "plan": stage.plan.model_dump(mode="json")}
                start = await prepare_plan(services, client, job.holder, "calibration.sequence", request, stage.plan,
                                           "off", meta={"calibration_sequence": True}, joint=job.joint)  # fmt: skip
                await send_plan(services, client, start)
                run_id = start.run_id
                job.run_ids.append(run_id)
                await self._wait_plan(client, job, done_s, stage.plan.duration_s, total_s)
                done_s += stage.plan.duration_s
                await wait_recorded(services, run_id, lambda: job.abort_requested, what="calibration: ")
                if job.abort_requested:
                    raise SequenceAbortedError
                (fit_ids if stage.role == "fit" else held_out).append(run_id)
            job.stage, job.step = "fitting", len(job.stages) + 1
            model, _ = client.model_in_force(job.joint)
            from app.ident.calibrate import fit_and_save

            result, profile = await run_in_threadpool(fit_and_save, services.settings.data_root, fit_ids, held_out,
                                                      model, job.rig)  # fmt: skip
            job.result, job.profile_id = {**result, "units": param_units(result.get("params", {}))}, profile.id
            services.audit.record(job.holder, "calibration.profile", {"profile_id": profile.id, "runs": fit_ids},
                                  "applied")  # fmt: skip
            if job.apply:
                await put_in_force(services, client, job.holder, profile.id, profile.model, force=False,
                                   joint=job.joint)  # fmt: skip
                job.applied = True
            job.progress = 1.0
            job.status = "completed"
        except SequenceAbortedError:
            job.status, job.error = "aborted", "aborted by the operator"
        except RefusedError as exc:  # a refusal on the way (the gate, the loop, a run not recorded)
            job.status, job.error = "failed", exc.text()
        except ValueError as exc:  # the fit's refusal: too little excitation, a value out of range
            job.status, job.error = "failed", one_line(exc)
        except Exception as exc:
            log.exception("calibration sequence failed")
            job.status, job.error = "failed", one_line(exc)
        services.events.publish("calibration_sequence", status=job.status, profile_id=job.profile_id)

    @staticmethod
    async def _wait_plan(client: ControlClient, job: CalibrationJob, done_s: float, plan_s: float,
                         total_s: float) -> None:  # fmt: skip
        """Until the stage's plan ends; its progress meanwhile; an abort request aborts it."""
        while True:
            st = client.state()
            if job.abort_requested:
                if st["plan_active"]:
                    await client.acall(Command(Cmd.ABORT), check=False)
                raise SequenceAbortedError
            if not st["plan_active"]:
                if int(st["plan_status"]) != PlanStatus.COMPLETED:
                    fault = client.fault_name(st["fault"]) if st["fault"] else "aborted"
                    raise ConflictError(f"calibration: the {job.stage} run ended: {fault}")
                return
            t = min(float(st["plan_t_s"]), plan_s)
            job.progress = 0.95 * (done_s + t) / total_s
            await asyncio.sleep(POLL_S)
