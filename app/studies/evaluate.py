"""One sweep point: a headless run and its metrics (and, if asked, the stability analysis).

Picklable and free of global state, so a point runs the same in this process, in a worker of
this machine's pool, or on a Dask worker.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

from pydantic import ValidationError

from app.analysis.summary import stability_of
from app.control.gains import PRESETS, resolve
from app.errors import validation_message
from app.experiments.metrics import NON_SCALAR_KEYS
from app.experiments.plans import parse_plan
from app.experiments.runner import run_metrics, simulate_plan
from app.studies.points import split_point
from drivers.params import JointParams
from drivers.sim.params import PlantParams


@dataclass(frozen=True)
class Study:
    """What every point of a study shares: the controller, its base gains, the plan."""

    controller: str
    plan: dict[str, Any]
    base_gains: dict[str, Any] = field(default_factory=dict)
    analysis: bool = False  # also the Hurwitz verdict on each point's plant
    model: dict[str, Any] | None = None  # the controller-side model (a calibration's); None: the paper's
    plant: dict[str, Any] | None = None  # the plant every point's keys go over (a rig's joint's); None: the paper's
    noise_stream: int = 0  # the joint's noise stream (app.experiments.runner.joint_rng)
    limit_rad: float | None = None  # the joint's angle limit, when tighter than its muscles' (a rig's)


def scalar_metrics(metrics: dict[str, Any]) -> dict[str, float | None]:
    """The metrics that are one number (the summary table's columns: plans.scalar_metric_keys)."""
    out: dict[str, float | None] = {}
    for k, v in metrics.items():
        if k in NON_SCALAR_KEYS or isinstance(v, bool) or not isinstance(v, int | float | type(None)):
            continue
        out[k] = None if v is None or not math.isfinite(float(v)) else float(v)
    return out


def point_setup(study: Study, point: dict[str, Any]) -> tuple[dict[str, Any], PlantParams, int]:
    """(gains, plant, seed) of a point, validated: ValueError names the field."""
    gains_over, plant_over, load_kg, seed = split_point(study.controller, point)
    gains = {**study.base_gains, **gains_over}
    resolve(study.controller, gains)  # ValueError naming the gain
    try:
        plant = PlantParams(**{**(study.plant or {}), **plant_over})
    except ValidationError as exc:  # one line naming the parameter and its range
        raise ValueError(f"{validation_message(exc)} (at the point {json.dumps(point)})") from None
    if load_kg:
        plant = plant.model_copy(update={"J": plant.inertia_with_load(load_kg)})
    plant.to_array()  # the muscle fit must exist for these A, B (ValueError if not)
    return gains, plant, seed


def evaluate(study: Study, point: dict[str, Any]) -> dict[str, Any]:
    """Run one point: {"point", "gains", "metrics" (all, as a run of the plan has them), "stable",
    "damping_min", "sim_wall_s"}."""
    gains, plant, seed = point_setup(study, point)
    model = JointParams.model_validate(study.model) if study.model is not None else None
    result = simulate_plan(parse_plan(study.plan), study.controller, gains, plant=plant, model=model, seed=seed,
                           stream=study.noise_stream, limit_rad=study.limit_rad)  # fmt: skip
    out: dict[str, Any] = {
        "point": point,
        "gains": result.gains,
        "metrics": run_metrics(result),
        "sim_wall_s": result.sim_wall_s,
        "stable": None,
        "damping_min": None,
    }
    if study.analysis:
        s = stability_of(PRESETS[study.controller].law, result.gains, linear_model(plant))
        if s:
            out["stable"] = bool(s["stable"])
            out["damping_min"] = float(s["damping_min"])
    return out


def linear_model(plant: PlantParams) -> JointParams:
    """The eq. 3–5 model with the plant's own parameters (what the analysis can speak for)."""
    return JointParams.model_validate(plant.model_dump(include=set(JointParams.model_fields)))


def evaluate_chunk(study: Study, points: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Several points in one call (one task per chunk keeps the executors' overhead small)."""
    return [evaluate(study, p) for p in points]
