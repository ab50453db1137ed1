"""Sweeps from the server: start one (a child process on the server's CPUs), follow it, get its summary.

A sweep simulates its points and never reaches the live loop, so its gains pass no stability
gate (the verdict on each point is in its summary, with `analysis`); every value is bounded.
"""

from __future__ import annotations

import json
import pathlib
from typing import Any, Literal

from fastapi import APIRouter, HTTPException, Path, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse
from pydantic import ValidationError

from app.errors import one_line
from app.experiments.runfile import RUN_ID_PATTERN, new_run_id
from app.studies.evaluate import Study
from app.studies.points import points_from, suggested_axes
from app.studies.sweep import read_summary, validate
from app.units import label_of, unit_of
from backend.deps import ServicesDep, TokenDep
from backend.schemas import ERRORS, ControllerName, SweepAxisPublic, SweepCreate, SweepPublic, SweepSummary

router = APIRouter(prefix="/api/sweeps", tags=["sweeps"], responses=ERRORS)
SweepId = Path(pattern=RUN_ID_PATTERN, description="A sweep id, as POST /api/sweeps returned it.")


def _points(body: SweepCreate, data_root: pathlib.Path) -> list[dict[str, Any]]:
    """The sweep's points, validated as `softarm sweep` does (422 naming the field before anything runs):
    on a rig's joint, its plant under each point and its noise stream (the model `softarm sweep` reads)."""
    try:
        plant, stream, limit = None, 0, None
        if body.rig is not None or body.joint is not None:
            from app.rigs.store import load_rig

            rig = load_rig(body.rig, data_root, "rig")
            joint = rig.joint(body.joint, "joint")
            plant, stream = joint.plant.model_dump(), rig.noise_streams()[rig.joints.index(joint)]
            limit = joint.angle_limit_rad
        points = points_from(body.grid, body.controller, body.random, body.seed)
        study = Study(body.controller, body.plan.model_dump(mode="json"), body.gains, plant=plant, noise_stream=stream,
                      limit_rad=limit)  # fmt: skip
        validate(study, points, body.executor)
    except ValueError as exc:
        raise HTTPException(status_code=422, detail=str(exc)) from None
    return points


def _argv(body: SweepCreate) -> list[str]:
    args = ["--controller", body.controller, "--plan", body.plan.kind, "--executor", body.executor,
            "--seed", str(body.seed)]  # fmt: skip
    for k, v in body.plan.model_dump(mode="json", exclude_defaults=True).items():
        if k != "kind":
            args += ["--plan-set", f"{k}={json.dumps(v)}"]
    for g in body.grid:
        args += ["--grid", g]
    for k, v in body.gains.items():
        args += ["--set", f"{k}={v}"]
    if body.random:
        args += ["--random", str(body.random)]
    if body.analysis:
        args.append("--analysis")
    if body.rig is not None:
        args += ["--rig", body.rig]
    if body.joint is not None:
        args += ["--joint", body.joint]
    return args


def _public(st: dict[str, Any]) -> SweepPublic:
    """A sweep's status as the wire type; a sweep.json that is not what a sweep writes is a failed sweep."""
    try:
        return SweepPublic.model_validate(st)
    except ValidationError as exc:
        return SweepPublic(sweep_id=str(st.get("sweep_id")), status="failed", detail=f"sweep.json: {one_line(exc)}")


@router.post("", status_code=status.HTTP_202_ACCEPTED)
async def start(body: SweepCreate, who: TokenDep, services: ServicesDep) -> SweepPublic:
    """Start a sweep off the live loop; 202 with its id. It needs the token, not the lease.

    The points run on the simulator in a child process, never on the loop: their gains are
    bounded (each gain's range), not gated by the stability analysis.
    """
    points = await run_in_threadpool(_points, body, services.settings.data_root)
    sweep_id = new_run_id()
    services.sweeps.start(sweep_id, _argv(body), len(points), services.settings.data_root)
    services.audit.record(who, "sweep", body.model_dump(mode="json"), "applied", sweep_id)
    return SweepPublic(sweep_id=sweep_id, status="running", points=len(points))


@router.get("/axes")
def axes(_: TokenDep, controller: ControllerName = "pi-mbpi") -> list[SweepAxisPublic]:
    """What a sweep of this controller can span, each with a range to start from: the plant's
    parameters and the controller's gains (its preset's value halved to doubled)."""
    return [SweepAxisPublic(key=a.key, kind=a.kind, label=label_of(a.key), unit=unit_of(a.key), start=a.start,  # type: ignore[arg-type]
                            stop=a.stop, n=a.n) for a in suggested_axes(controller)]  # fmt: skip


@router.get("")
def list_sweeps(_: TokenDep, services: ServicesDep) -> list[SweepPublic]:
    """Every sweep on disk or running, newest first."""
    out = []
    for sid in services.sweeps.ids():
        st = services.sweeps.status(sid)
        if st is not None:
            out.append(_public({k: v for k, v in st.items() if k != "spec"}))
    return out


@router.get("/{sweep_id}")
def get_sweep(_: TokenDep, services: ServicesDep, sweep_id: str = SweepId) -> SweepPublic:
    """running, completed (with what was swept and how long it took) or failed (with why)."""
    st = services.sweeps.status(sweep_id)
    if st is None:
        raise HTTPException(status_code=404, detail=f"sweep_id: no sweep {sweep_id!r}")
    return _public(st)


@router.get("/{sweep_id}/summary", response_model=None, responses={200: {"model": SweepSummary}})
def summary(
    _: TokenDep, services: ServicesDep, sweep_id: str = SweepId, format: Literal["csv", "json"] = "csv"
) -> FileResponse | SweepSummary:
    """The summary table: one row per point (its values, stability, metrics), as CSV or as JSON
    (typed cells: numbers, booleans, null where a metric did not happen)."""
    path = services.sweeps.summary(sweep_id)
    if path is None:
        raise HTTPException(status_code=404, detail=f"sweep_id: no finished sweep {sweep_id!r}")
    if format == "json":
        columns, rows = read_summary(path)
        return SweepSummary(sweep_id=sweep_id, columns=columns, rows=rows)
    return FileResponse(path, media_type="text/csv", filename=f"sweep-{sweep_id}.csv")
