"""A sweep: points over gains and plant parameters, run on an executor, kept on disk.

Writes `<data>/sweeps/<sweep_id>/summary.csv` (one row per point: its values, the scalar
metrics, the stability verdict) and `sweep.json` (what was swept, how, how long it took), and
one catalog entry per point (no signals are kept: a sweep point's run can be re-run
headless from its entry).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from app.channels import TICK_HZ
from app.control.gains import resolve
from app.experiments.catalog import Catalog
from app.experiments.plans import parse_plan, scalar_metric_keys
from app.experiments.runfile import RunMeta, new_run_id, utc_now_iso
from app.studies.choices import STUDY_PLANS, parse_executor
from app.studies.evaluate import Study, point_setup, scalar_metrics
from app.studies.executors import Progress, check_executor, run_points
from app.studies.points import check_count
from drivers.params import JointParams

SUMMARY = "summary.csv"
SPEC = "sweep.json"


@dataclass
class SweepResult:
    """What a sweep produced, and where."""

    sweep_id: str
    directory: Path
    points: int
    wall_s: float  # running the points
    executor: str
    rows: list[dict[str, Any]]
    write_s: float = 0.0  # the summary, its spec and the catalog entries

    @property
    def per_point_ms(self) -> float:
        return 1e3 * self.wall_s / max(1, self.points)


def study_plan_kind(kind: Any) -> str:
    """A plan kind one study point can run (every kind but critical-gain); ValueError otherwise."""
    if kind not in STUDY_PLANS:
        raise ValueError(f"plan.kind: {kind!r} is not a plan a study point runs; allowed: {', '.join(STUDY_PLANS)}")
    return str(kind)


def validate(study: Study, points: list[dict[str, Any]], executor: str = "local") -> None:
    """Everything a sweep is given, before anything runs: bad input changes nothing.

    The one check of `softarm sweep`, `softarm robustness` and POST /api/sweeps: a plan one run
    can be (not critical-gain), 1 to MAX_POINTS points, every point's gains and plant, and an
    executor that is `local` or a Dask scheduler that answers as one.
    """
    study_plan_kind(study.plan.get("kind"))
    if not points:
        raise ValueError("grid: no points (give --grid KEY=START:STOP:N)")
    check_count(len(points))
    parse_executor(executor)
    parse_plan(study.plan)
    resolve(study.controller, study.base_gains)
    for p in points:
        point_setup(study, p)
    check_executor(executor)  # last: the only check that waits (a scheduler's answer, bounded)


def columns(plan_kind: str) -> tuple[str, ...]:
    """The metric columns of a sweep's summary for a plan (what --sort and --metric may name)."""
    return ("stable", "damping_min", *scalar_metric_keys(plan_kind))


def check_metric(plan_kind: Any, metric: str, field: str = "metric") -> str:
    """`metric` as a column of the summary of a sweep of `plan_kind`; ValueError naming the allowed ones."""
    allowed = columns(study_plan_kind(plan_kind))
    if metric not in allowed:
        raise ValueError(f"{field}: {metric!r} is not a metric of a {plan_kind} run; allowed: {', '.join(allowed)}")
    return metric


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def summary_rows(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One flat row per point: index, the point's values, stability, scalar metrics."""
    rows = []
    for i, r in enumerate(results):
        row: dict[str, Any] = {"index": i, **r["point"], "stable": r["stable"], "damping_min": r["damping_min"]}
        row.update(scalar_metrics(r["metrics"]))
        rows.append(row)
    return rows


def _csv(rows: list[dict[str, Any]]) -> str:
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, restval="")
    w.writeheader()
    w.writerows({k: ("" if v is None else v) for k, v in row.items()} for row in rows)
    return buf.getvalue()


def _cell(text: str) -> float | bool | str | None:
    """One summary cell as written by _csv: empty is None, True/False booleans, else a number
    (a non-finite one is None: it did not happen) or the text itself."""
    if text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    try:
        v = float(text)
    except ValueError:
        return text
    return v if math.isfinite(v) else None


def read_summary(path: Path) -> tuple[list[str], list[dict[str, float | bool | str | None]]]:
    """A sweep's summary.csv read back: its columns and one typed dict per point."""
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        rows = [{k: _cell(v) for k, v in row.items()} for row in reader]
        return list(reader.fieldnames or []), rows


def run_sweep(
    study: Study,
    points: list[dict[str, Any]],
    data_dir: Path,
    executor: str = "local",
    workers: int | None = None,
    progress: Progress | None = None,
    spec: dict[str, Any] | None = None,
    sweep_id: str | None = None,
) -> SweepResult:
    """Validate, run every point, write the summary and the catalog entries."""
    validate(study, points, executor)
    sweep_id = sweep_id or new_run_id()
    t_all = time.perf_counter()
    started = utc_now_iso()
    t0 = time.perf_counter()
    results = run_points(study, points, executor, workers, progress)
    wall = time.perf_counter() - t0
    directory = data_dir / "sweeps" / sweep_id
    directory.mkdir(parents=True, exist_ok=True)
    rows = summary_rows(results)
    _atomic_text(directory / SUMMARY, _csv(rows))
    doc = {
        "sweep_id": sweep_id,
        "started_utc": started,
        "finished_utc": datetime.now(UTC).isoformat(),
        "study": asdict(study),
        "spec": spec or {},
        "executor": executor,
        "points": len(points),
        "wall_s": wall,
        "per_point_ms": 1e3 * wall / len(points),
    }
    _atomic_text(directory / SPEC, json.dumps(doc, indent=2) + "\n")
    plan = parse_plan(study.plan)
    model = JointParams().model_dump()
    metas = [
        RunMeta(
            run_id=f"{sweep_id}-{i:05d}",
            plan=plan.model_dump(mode="json"),
            plan_kind=plan.kind,
            controller=study.controller,
            gains=r["gains"],
            plant={k: v for k, v in r["point"].items() if k not in r["gains"]},
            model=model,
            seed=int(r["point"].get("seed", 0)),
            started_utc=started,
            duration_s=plan.duration_s,
            status="completed",
            metrics=r["metrics"],
            sample_rate_hz=TICK_HZ,
            sweep_id=sweep_id,
        )
        for i, r in enumerate(results)
    ]
    with Catalog(data_dir) as cat:
        cat.add_many(metas, directory / SUMMARY)
    return SweepResult(sweep_id, directory, len(points), wall, executor, rows, time.perf_counter() - t_all - wall)
