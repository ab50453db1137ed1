"""Run an experiment end to end: simulate, measure, and keep the run (file and catalog).

The CLI calls this; later the server's experiments API and the sweeps will too, so a run
started anywhere lands in the same run files and catalog with the same metrics.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from app.experiments.catalog import Catalog, run_path
from app.experiments.plans import (
    CriticalGainPlan,
    Plan,
    controller_of,
    runs_controller,
)
from app.experiments.runfile import RunMeta, new_run_id, write_run
from app.experiments.runner import TICK_HZ, SimResult, run_metrics, simulate_plan
from drivers.params import JointParams
from drivers.sim.params import PlantParams

log = logging.getLogger(__name__)


@dataclass
class Outcome:
    """A finished run as the CLI's --json reports it."""

    run_id: str
    result: SimResult
    metrics: dict[str, Any]
    wall_s: float
    path: Path | None

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second of the simulation itself."""
        return self.result.sim_s / max(self.result.sim_wall_s, 1e-12)

    def summary(self) -> dict[str, Any]:
        return {
            "run_id": self.run_id,
            "plan": self.result.plan.model_dump(mode="json"),
            "controller": self.result.spec.name,
            "metrics": self.metrics,
            "wall_s": self.wall_s,
            "realtime_factor": self.realtime_factor,
            "path": str(self.path) if self.path else None,
        }


def _simulate(
    plan: Plan,
    controller: str,
    gains: dict[str, Any] | None,
    plant: PlantParams,
    model: JointParams,
    seed: int,
    duration_s: float | None,
) -> tuple[SimResult, dict[str, Any]]:
    if isinstance(plan, CriticalGainPlan):
        from app.experiments.critical import find_critical_gain  # scipy's linear algebra: this plan only

        found = find_critical_gain(plan, plant, model, seed)
        result = found.run
        metrics = {
            **run_metrics(result),
            "K_crit": found.K_crit,
            "T_crit_s": found.T_crit_s,
            "zn_gains": found.zn.model_dump(),
            "trials": found.trials,
        }
        return result, metrics
    result = simulate_plan(plan, controller, gains, plant, model, seed, duration_s)
    return result, run_metrics(result)


def run_experiment(
    plan: Plan,
    controller: str,
    gains: dict[str, Any] | None = None,
    plant: PlantParams | None = None,
    model: JointParams | None = None,
    seed: int = 0,
    duration_s: float | None = None,
    save: bool = True,
    data_dir: Path | None = None,
    keep_signals: bool = True,
    calibration: str | None = None,
) -> Outcome:
    """Simulate `plan` headless, compute its metrics and (with save) write and catalogue it.

    A plan that runs no controller (open-loop-step) runs, and is catalogued, as "off".
    `calibration` names the profile `model` came from, for the run file.
    """
    t0 = time.perf_counter()
    if not runs_controller(plan):
        controller, gains = controller_of(plan, controller), None
    plant = plant or PlantParams()
    model = model or JointParams()
    started = datetime.now(UTC)
    result, metrics = _simulate(plan, controller, gains, plant, model, seed, duration_s)
    run_id = new_run_id(started)
    path: Path | None = None
    if save:
        catalog = Catalog(data_dir)
        path = run_path(catalog.root, run_id)
        meta = RunMeta(
            run_id=run_id,
            plan=plan.model_dump(mode="json"),
            plan_kind=plan.kind,
            controller=result.spec.name,
            gains=result.gains,
            plant=plant.model_dump(mode="json"),
            model=model.model_dump(mode="json"),
            calibration=calibration,
            seed=seed,
            started_utc=started.isoformat(),
            duration_s=result.sim_s,
            status="completed",
            metrics=metrics,
            sample_rate_hz=TICK_HZ,
        )
        write_run(path, meta, result.channels())
        catalog.add(meta, path)
    if not keep_signals:
        result.data = result.data[:0]
    return Outcome(run_id, result, metrics, time.perf_counter() - t0, path)
