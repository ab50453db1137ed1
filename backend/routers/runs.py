"""Recorded runs: the catalog, one run's metadata and metrics, its data as CSV or HDF5."""

from __future__ import annotations

import logging
from typing import Any, Literal

import numpy as np
from fastapi import APIRouter, HTTPException, Path, Query
from fastapi.responses import FileResponse, StreamingResponse
from pydantic import ValidationError

from app.experiments.catalog import Catalog, CatalogEntry
from app.experiments.runfile import RUN_ID_PATTERN, iter_csv, read_run
from backend.deps import ServicesDep, TokenDep
from backend.schemas import ERRORS, RunMetrics, RunPublic, RunSignals
from backend.telemetry import decimate_minmax

log = logging.getLogger(__name__)
router = APIRouter(prefix="/api/runs", tags=["runs"], responses=ERRORS)
RunId = Path(pattern=RUN_ID_PATTERN, description="A run id.")


def _metrics(run_id: str, metrics: dict[str, Any]) -> RunMetrics:
    """The run's metrics as the wire type; a key a catalog of another version fills otherwise is left out."""
    try:
        return RunMetrics.model_validate(metrics)
    except ValidationError as exc:
        bad = {str(e["loc"][0]) for e in exc.errors() if e["loc"]}
        log.warning("run %s: metrics %s left out (%s)", run_id, sorted(bad), exc.errors()[0]["msg"])
        return RunMetrics.model_validate({k: v for k, v in metrics.items() if k not in bad})


def _public(e: CatalogEntry, meta: bool = False) -> RunPublic:
    return RunPublic(
        run_id=e.run_id,
        started_utc=e.started_utc,
        plan_kind=e.plan_kind,
        controller=e.controller,
        status=e.status,
        duration_s=e.duration_s,
        seed=e.seed,
        campaign_id=e.meta.campaign_id,
        campaign_item=e.meta.campaign_item,
        rig=str(e.meta.rig.get("name")) if e.meta.rig else None,
        joint=e.meta.joint,
        metrics=_metrics(e.run_id, e.metrics),
        meta=e.meta.model_dump(mode="json") if meta else None,
    )


def _entry(services: ServicesDep, run_id: str) -> CatalogEntry:
    entry = Catalog(services.settings.data_root).get(run_id)
    if entry is None:
        raise HTTPException(status_code=404, detail=f"run_id: no run {run_id!r}")
    return entry


def _no_signals(entry: CatalogEntry) -> None:
    """A sweep point keeps metrics only: 409 pointing at its sweep's summary."""
    if entry.meta.sweep_id:
        detail = (f"run_id: {entry.run_id} is a point of sweep {entry.meta.sweep_id}; "
                  f"it keeps metrics, not signals (summary: {entry.relpath})")  # fmt: skip
        raise HTTPException(status_code=409, detail=detail)


@router.get("")
def list_runs(
    _: TokenDep,
    services: ServicesDep,
    plan: str | None = Query(None, max_length=64, description="Plan kind (step, sine, load, ...)."),
    controller: str | None = Query(None, max_length=64),
    status: str | None = Query(None, max_length=16),
    sweep: str | None = Query(None, max_length=128, description="Only the points of this sweep (left out otherwise)."),
    campaign: str | None = Query(None, max_length=128, description="Only the runs of this campaign."),
    joint: str | None = Query(None, max_length=32, description="Only the runs on this joint of a rig."),
    limit: int = Query(200, ge=1, le=10_000),
) -> list[RunPublic]:
    """Runs newest first, filtered by plan kind, controller, status, campaign and joint; sweep points only by
    sweep id."""
    entries = Catalog(services.settings.data_root).list(
        plan_kind=plan,
        controller=controller,
        status=status,
        limit=limit,
        sweep_id=sweep,
        campaign_id=campaign,
        joint=joint,
    )
    return [_public(e) for e in entries]


@router.get("/{run_id}")
def get_run(_: TokenDep, services: ServicesDep, run_id: str = RunId) -> RunPublic:
    """One run's metadata and metrics."""
    return _public(_entry(services, run_id), meta=True)


@router.get("/{run_id}/data", response_model=None)
def run_data(
    _: TokenDep,
    services: ServicesDep,
    run_id: str = RunId,
    format: Literal["csv", "hdf5"] = Query("csv"),
) -> StreamingResponse | FileResponse:
    """The run's 2 kHz signals: CSV (streamed) or its HDF5 file. Paths never leave the data dir."""
    entry = _entry(services, run_id)
    _no_signals(entry)
    path = entry.path  # resolved inside the data dir by the catalog
    if not path.is_file():
        raise HTTPException(status_code=409, detail=f"run_id: {run_id} is still being recorded")
    if format == "hdf5":
        return FileResponse(path, media_type="application/x-hdf5", filename=f"{run_id}.h5")
    return StreamingResponse(
        iter_csv(path), media_type="text/csv", headers={"Content-Disposition": f'attachment; filename="{run_id}.csv"'}
    )


@router.get("/{run_id}/signals")
def run_signals(
    _: TokenDep,
    services: ServicesDep,
    run_id: str = RunId,
    channels: str = Query("t_s,reference_rad,angle_rad", max_length=512, description="Comma-separated channels."),
    max_samples: int = Query(4000, ge=2, le=200_000, description="Decimate (min/max kept) to at most this many."),
) -> RunSignals:
    """Some of a run's signals as JSON arrays, decimated for plotting (the panel's overlays)."""
    entry = _entry(services, run_id)
    _no_signals(entry)
    if not entry.path.is_file():
        raise HTTPException(status_code=409, detail=f"run_id: {run_id} is still being recorded")
    _meta, data = read_run(entry.path)
    wanted = ["t_s", *[c for c in (x.strip() for x in channels.split(",")) if c and c != "t_s"]]
    unknown = [c for c in wanted if c not in data]
    if unknown:
        raise HTTPException(status_code=422, detail=f"channels: unknown {', '.join(unknown)}; allowed: "
                                                    f"{', '.join(data)}")  # fmt: skip
    rows = decimate_minmax(np.column_stack([data[c] for c in wanted]), max_samples)
    return RunSignals(run_id=run_id, n=int(rows.shape[0]), decimated=rows.shape[0] < data["t_s"].size,
                      channels={c: [float(v) if np.isfinite(v) else None for v in rows[:, i]]
                                for i, c in enumerate(wanted)})  # fmt: skip
