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
from typing import TYPE_CHECKING, Any

from app.experiments.catalog import Catalog, run_path
from app.experiments.plans import (
    CriticalGainPlan,
    PathPlan,
    Plan,
    controller_of,
    rig_metrics,
    runs_controller,
)
from app.experiments.runfile import RunMeta, new_run_id, write_run
from app.experiments.runner import TICK_HZ, RigJointRun, SimResult, run_metrics, simulate_plan, simulate_rig_plan
from drivers.params import JointParams
from drivers.sim.params import PlantParams

if TYPE_CHECKING:
    from app.rigs.model import Rig, RigJoint

log = logging.getLogger(__name__)


@dataclass
class Outcome:
    """A finished run as the CLI's --json reports it."""

    run_id: str
    result: SimResult
    metrics: dict[str, Any]
    wall_s: float
    path: Path | None
    rig: str | None = None  # a rig of several joints: its name, and the joint the plan targeted
    joint: str | None = None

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
            **({"rig": self.rig, "joint": self.joint} if self.rig is not None else {}),
        }


def _simulate(
    plan: Plan,
    controller: str,
    gains: dict[str, Any] | None,
    plant: PlantParams,
    model: JointParams,
    seed: int,
    duration_s: float | None,
    limit_rad: float | None = None,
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
    result = simulate_plan(plan, controller, gains, plant, model, seed, duration_s, limit_rad=limit_rad)
    return result, run_metrics(result)


def _simulate_rig(
    plan: Plan,
    rig: Rig,
    target: str,
    controller: str,
    gains: dict[str, Any] | None,
    plant: PlantParams,
    model: JointParams,
    seed: int,
    duration_s: float | None,
    data_dir: Path | None = None,
) -> tuple[SimResult, dict[str, Any], dict[str, SimResult]]:
    """The plan on the rig's joint `target` (on `plant`, its controller on `model`), the others
    holding, each on its controller-side model (its calibration profile's where it names one, found
    in `data_dir`): the target's run, its metrics with every joint's under `joints`, the others' runs."""
    if isinstance(plan, CriticalGainPlan):
        raise ValueError("critical-gain: a search on one joint; run it on a rig of that joint alone")
    driven = plan.driven(target) if isinstance(plan, PathPlan) else [target]  # a path: a column per joint
    joints = [
        RigJointRun(j.name, plant, model, True, stream, j.angle_limit_rad, driven.index(j.name))
        if j.name == target
        else RigJointRun(j.name, j.plant, held_model(j, data_dir), j.name in driven, stream, j.angle_limit_rad,
                         driven.index(j.name) if j.name in driven else 0)
        for j, stream in zip(rig.joints, rig.noise_streams(), strict=True)
    ]  # fmt: skip
    runs = simulate_rig_plan(plan, joints, controller, gains, seed, duration_s)
    by_name = {jr.name: run for jr, run in zip(joints, runs, strict=True)}
    result = by_name.pop(target)
    # A held joint ran no plan: how it tracked its reference (a plan's own metrics judge the plan's joint).
    each = {jr.name: (run.data, run.model.dp_max) for jr, run in zip(joints, runs, strict=True)}
    return result, rig_metrics(run_metrics(result), target, each), by_name


def path_target(plan: PathPlan, rig: Rig | None, joint: str | None) -> str:
    """The run's joint of a path that names the joints it drives: `joint` if it drives it, else its
    first; ValueError naming the field for a joint the rig lacks or the path does not drive."""
    if rig is None:
        raise ValueError(f"plan.joints: a path over joints ({', '.join(plan.joints)}) needs a rig (--rig)")
    for k, name in enumerate(plan.joints):
        rig.joint(name, f"plan.joints.{k}")  # ValueError naming it and the rig's joints
    if joint is not None and joint not in plan.joints:
        raise ValueError(f"joint: the path drives {', '.join(plan.joints)}, not {joint}")
    return joint if joint is not None else plan.joints[0]


def held_model(joint: RigJoint, data_dir: Path | None) -> JointParams:
    """The controller-side model a rig's joint runs on: its calibration profile's when it names one
    (ValueError naming the joint's `calibration` if the profile is not there), else its description's."""
    if joint.calibration is None:
        return joint.controller_model()
    from app.ident.profiles import load_profile
    from app.settings import load_settings

    root = Path(data_dir).expanduser().resolve() if data_dir is not None else load_settings().data_root
    return load_profile(root, joint.calibration, f"joints.{joint.name}.calibration").model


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
    rig: Rig | None = None,
    joint: str | None = None,
) -> Outcome:
    """Simulate `plan` headless, compute its metrics and (with save) write and catalogue it.

    A plan that runs no controller (open-loop-step) runs, and is catalogued, as "off".
    `calibration` names the profile `model` came from, for the run file. On a `rig` of several
    joints the plan targets `joint` (its first by default), whose plant and model are `plant` and
    `model`, while every other joint holds its rest angle under the same controller; the metrics
    are the target's, with every joint's under `joints.<name>`, and the file keeps every joint.
    """
    t0 = time.perf_counter()
    if not runs_controller(plan):
        controller, gains = controller_of(plan, controller), None
    plant = plant or PlantParams()
    model = model or JointParams()
    started = datetime.now(UTC)
    others: dict[str, SimResult] = {}
    # A rig of several joints (or one joint on a stream of its own) runs in the rig's engine; one joint
    # on stream 0 is the one-joint run softarm has always made (the same run, bit for bit).
    on_rig = rig is not None and (len(rig.joints) > 1 or rig.noise_streams() != [0])
    if isinstance(plan, PathPlan) and plan.joints:
        joint = path_target(plan, rig, joint)
    target = rig.joint(joint, "joint") if rig is not None else None  # recorded with the run whenever given
    if rig is not None and target is not None and on_rig:
        result, metrics, others = _simulate_rig(plan, rig, target.name, controller, gains, plant, model, seed,
                                                duration_s, data_dir)  # fmt: skip
    else:
        limit = target.angle_limit_rad if target is not None else None
        result, metrics = _simulate(plan, controller, gains, plant, model, seed, duration_s, limit)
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
            rig=rig.document() if target is not None and rig is not None else None,
            joint=target.name if target is not None else None,
        )
        write_run(path, meta, result.channels(), {name: r.channels() for name, r in others.items()})
        catalog.add(meta, path)
    if not keep_signals:
        result.data = result.data[:0]
    return Outcome(run_id, result, metrics, time.perf_counter() - t0, path,
                   rig.name if target is not None and rig is not None else None,
                   target.name if target is not None else None)  # fmt: skip
