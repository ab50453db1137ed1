"""Model-based auto-tuning: search a controller's gains on the simulator against the paper's demands.

The paper asks for (1) fast, exact following, (2) robustness to the 0.8 kg load and (3) overshoot
below 10 %. Here (1) is the objective (IAE, ITAE or the largest error), (2) is the set of
scenarios a candidate is scored on together (J 0.0085 and 0.036 kg·m², each with the actuator's
A and B spread by ±20 %; the controller's model stays nominal, so this is model mismatch), and
(3) is one of the demands, which are soft constraints (penalties). A candidate the stability
analysis calls unstable on any scenario's linear model is rejected before it is simulated.

The optimiser is scipy's differential evolution over log10 of the gains (they span decades),
seeded with the controller's presets, with a fixed seed and a budget of candidates. Each
generation's candidates run together through `run_points`, so every core (or a Dask cluster)
is busy.
"""

from __future__ import annotations

import logging
import math
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from pydantic import ValidationError

from app.analysis.summary import stability_of
from app.control.gains import PRESETS, resolve
from app.control.laws import LAWS
from app.control.layout import Law
from app.errors import validation_message
from app.experiments.plans import parse_plan
from app.names import TUNED_PRESETS
from app.paper import PAPER
from app.studies.choices import (
    DEFAULT_BUDGET,
    DEFAULT_DEMANDS,
    DEMAND_METRICS,
    MIN_BUDGET,
    OBJECTIVES,
    PLAN_CHOICES,
    STEP_METRICS,
    parse_executor,
)
from app.studies.evaluate import Study, linear_model, scalar_metrics
from app.studies.executors import check_executor, run_points
from drivers.params import JointParams
from drivers.sim.params import PlantParams

log = logging.getLogger(__name__)

WORST_METRICS: tuple[str, ...] = (
    "rise_time_s",
    "overshoot_pct",
    "settling_time_s",
    "max_abs_error_rad",
    "iae",
    "itae",
    "ise",
    "rms_error_rad",
    "saturation_fraction",
)
"""Metrics where larger is worse: their worst case (max; None = never, worse than any number)."""

DEMAND_WEIGHT = 10.0
"""Score factor per unit of relative violation: overshoot 11 % against < 10 % doubles the score."""
VIOLATION_CAP = 10.0
"""A demand's relative violation is capped here, and a metric that never comes (None) counts this."""
REJECTED_SCORE = 1e6
"""What the optimiser sees for a candidate the stability analysis rejects (never simulated)."""
NOISE_SEED = 0
"""The sensors' noise seed of every run: the objective is deterministic."""

J_NO_LOAD = PlantParams().J
J_LOAD = PlantParams().inertia_with_load(PAPER.load_mass_kg.value)  # 0.036 kg·m², the paper's experiment (c)

Progress = Callable[[float], None]
"""Called with the number of candidates just scored (fractions while a generation simulates)."""


@dataclass(frozen=True)
class Demand:
    """One demand `NAME<LIMIT` on the worst case of a metric over the scenarios."""

    name: str
    limit: float

    @property
    def metric(self) -> str:
        """The metric the demand bounds."""
        return DEMAND_METRICS[self.name]

    @property
    def text(self) -> str:
        """The demand as typed (`overshoot<10`)."""
        return f"{self.name}<{self.limit:g}"

    def violation(self, worst: float | None) -> float:
        """Relative excess over the limit, 0 when met; VIOLATION_CAP when the metric never comes."""
        if worst is None:
            return VIOLATION_CAP
        return min(VIOLATION_CAP, max(0.0, (worst - self.limit) / self.limit))


def parse_demands(text: str) -> tuple[Demand, ...]:
    """`overshoot<10,settle<0.5` → demands; ValueError naming the field and the allowed names."""
    allowed = ", ".join(DEMAND_METRICS)
    out: list[Demand] = []
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        name, sep, raw = (s.strip() for s in item.partition("<"))
        if not sep or not name or not raw:
            raise ValueError(f"demands: {item!r}: expected NAME<LIMIT with NAME one of {allowed}")
        if name not in DEMAND_METRICS:
            raise ValueError(f"demands: unknown {name!r}; allowed: {allowed}")
        try:
            limit = float(raw)
        except ValueError:
            raise ValueError(f"demands: {name}: limit must be a number (got {raw!r})") from None
        if not (math.isfinite(limit) and limit > 0.0):
            raise ValueError(f"demands: {name}: limit must be a positive finite number (got {raw!r})")
        if any(d.name == name for d in out):
            raise ValueError(f"demands: {name} is given twice")
        out.append(Demand(name, limit))
    return tuple(out)


@dataclass(frozen=True)
class Scenario:
    """One plant a candidate is scored on: an inertia and the actuator's A, B scaled (from the
    nominal A0, B0: the paper's, a rig joint's or a calibration's), over `base` (a rig joint's
    plant: every other parameter its own; empty: the paper's)."""

    J: float
    A_scale: float = 1.0
    B_scale: float = 1.0
    A0: float = PlantParams().A
    B0: float = PlantParams().B
    base: tuple[tuple[str, float], ...] = ()

    @property
    def name(self) -> str:
        """`J=0.036 A×0.8 B×1.2`: how tables and the demands' worst cases refer to it."""
        spread = "nominal" if self.A_scale == self.B_scale == 1.0 else f"A×{self.A_scale:g} B×{self.B_scale:g}"
        return f"J={self.J:.3g} {spread}"

    def point(self) -> dict[str, float]:
        """The simulator parameters of this scenario, as a sweep point's keys."""
        return {"J": self.J, "A": self.A0 * self.A_scale, "B": self.B0 * self.B_scale}

    def plant(self) -> PlantParams:
        """The simulator's parameters of this scenario (the controller's model stays nominal): what
        the study simulates (its plant under the point's keys), and what the linear check judges."""
        return PlantParams(**{**dict(self.base), **self.point()})


def scenarios(
    spread: float = 0.2, model: dict[str, Any] | None = None, plant: dict[str, Any] | None = None
) -> tuple[Scenario, ...]:
    """Both inertias × (nominal and the four A, B corners at ±spread); spread 0: nominal only.

    The nominal is the paper's joint, or `plant` (a rig's joint's), or `model` (a calibration's: its
    A, B and J, the load added).
    """
    if not 0.0 <= spread < 0.5:
        raise ValueError(f"spread: must lie within [0, 0.5) (got {spread})")
    corners = [(1.0, 1.0)]
    if spread > 0.0:
        lo, hi = 1.0 - spread, 1.0 + spread
        corners += [(lo, lo), (lo, hi), (hi, lo), (hi, hi)]
    own = plant or model
    base = PlantParams(**own) if own else PlantParams()
    inertias = (base.J, base.inertia_with_load(PAPER.load_mass_kg.value)) if own else (J_NO_LOAD, J_LOAD)
    over = tuple(sorted((plant or {}).items()))  # a rig joint's plant under every scenario's keys
    out = tuple(Scenario(J, a, b, base.A, base.B, over) for J in inertias for a, b in corners)
    for s in out:
        s.plant().to_array()  # the muscle fit must exist at every corner (ValueError if not)
    return out


def search_space(controller: str) -> dict[str, tuple[float, float]]:
    """The tuned gains of a controller and their (low, high) ranges, checked against its gains model."""
    if controller not in TUNED_PRESETS:
        raise ValueError(f"controller: {controller!r} cannot be tuned; allowed: {', '.join(TUNED_PRESETS)}")
    bounds = dict(LAWS[PRESETS[controller].law].search)
    for corner in (0, 1):
        resolve(controller, {k: b[corner] for k, b in bounds.items()})  # ValueError naming a gain
    return bounds


@dataclass(frozen=True)
class TuneSpec:
    """What to tune and how: the controller, the objective, demands, plans, budget and where to run."""

    controller: str
    objective: str = "iae"
    demands: tuple[Demand, ...] = field(default_factory=lambda: parse_demands(DEFAULT_DEMANDS))
    plans: tuple[dict[str, Any], ...] = PLAN_CHOICES["step"]
    budget: int = DEFAULT_BUDGET  # candidates the optimiser may propose (the presets come on top)
    seed: int = 0
    spread: float = 0.2
    min_damping: float = 0.0  # reject when the least damped linear pole is below this (0: stable suffices)
    executor: str = "local"
    workers: int | None = None
    model: dict[str, Any] | None = None  # the controller-side model and the scenarios' nominal (a calibration's)
    calibration: str | None = None  # the profile `model` came from, for the result
    plant: dict[str, Any] | None = None  # the scenarios' nominal plant (a rig's joint's; None: from `model`)
    noise_stream: int = 0  # the joint's noise stream (app.experiments.runner.joint_rng)
    limit_rad: float | None = None  # the joint's angle limit, when tighter than its muscles' (a rig's)

    def validate(self) -> None:
        """ValueError naming the first bad field, before anything runs."""
        search_space(self.controller)
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective: unknown {self.objective!r}; allowed: {', '.join(OBJECTIVES)}")
        if not self.plans:
            raise ValueError("plan: at least one plan")
        for plan in self.plans:
            if plan.get("kind") not in ("step", "sine"):
                raise ValueError(f"plan: unknown kind {plan.get('kind')!r}; allowed: step, sine")
            parse_plan(plan)
        if self.budget < MIN_BUDGET:
            raise ValueError(f"budget: at least {MIN_BUDGET} candidates (got {self.budget})")
        if self.model is not None:
            try:
                JointParams.model_validate(self.model)
            except ValidationError as exc:
                raise ValueError(f"model.{validation_message(exc)}") from None
        scenarios(self.spread, self.model, self.plant)
        if not 0.0 <= self.min_damping < 1.0:
            raise ValueError(f"min_damping: must lie within [0, 1) (got {self.min_damping})")
        parse_executor(self.executor)
        if self.workers is not None and self.workers < 1:
            raise ValueError(f"workers: at least 1 (got {self.workers})")
        check_executor(self.executor)  # last: the only check that waits (a scheduler's answer, bounded)


@dataclass(frozen=True)
class DemandCheck:
    """A demand against a candidate's worst case, and which scenario gave it."""

    demand: str
    metric: str
    limit: float
    worst: float | None
    scenario: str | None
    met: bool


@dataclass
class Scorecard:
    """One gain set scored: stability over the scenarios, metrics per plan and scenario, demands, score."""

    name: str
    gains: dict[str, Any]
    stable: bool
    damping_min: float | None
    score: float
    metrics: dict[str, dict[str, Any]]  # plan kind → {"worst": {metric: v}, "scenarios": {name: {metric: v}}}
    demands: list[DemandCheck]

    @property
    def meets_demands(self) -> bool:
        """Every demand met on every scenario of the plans it applies to."""
        return all(d.met for d in self.demands)

    def worst(self, plan: str, metric: str) -> float | None:
        """A metric's worst case over the scenarios of one plan (None: never, or not measured)."""
        return self.metrics.get(plan, {}).get("worst", {}).get(metric)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready data."""
        return {
            "name": self.name,
            "gains": self.gains,
            "stable": self.stable,
            "damping_min": self.damping_min,
            "score": self.score,
            "meets_demands": self.meets_demands,
            "demands": [d.__dict__ for d in self.demands],
            "metrics": self.metrics,
        }


@dataclass
class TuneResult:
    """The best gains found, with their scorecard beside the presets', and what the search cost."""

    spec: TuneSpec
    tuned_gains: tuple[str, ...]
    best: Scorecard
    presets: list[Scorecard]
    candidates: int  # scored by the optimiser (rejected or simulated)
    evaluations: int  # candidates simulated (on every scenario and plan)
    rejected_unstable: int  # rejected by the analysis (unstable, or damped below min_damping), never simulated
    simulations: int  # single runs, presets included
    generations: int
    history: list[float]  # best score after each generation
    wall_s: float

    @property
    def gains(self) -> dict[str, float]:
        """The tuned gains alone (the other gains stay the controller's preset's)."""
        return {k: self.best.gains[k] for k in self.tuned_gains}

    def to_dict(self) -> dict[str, Any]:
        """The `--json` object: gains, metrics, meets_demands, evaluations first."""
        return {
            "gains": self.gains,
            "metrics": self.best.metrics,
            "meets_demands": self.best.meets_demands,
            "evaluations": self.evaluations,
            "controller": self.spec.controller,
            "objective": self.spec.objective,
            "plans": [p.get("kind") for p in self.spec.plans],
            "scenarios": [s.name for s in scenarios(self.spec.spread, self.spec.model, self.spec.plant)],
            "calibration": self.spec.calibration,
            "score": self.best.score,
            "stable": self.best.stable,
            "damping_min": self.best.damping_min,
            "demands": [d.__dict__ for d in self.best.demands],
            "all_gains": self.best.gains,
            "presets": {p.name: p.to_dict() for p in self.presets},
            "candidates": self.candidates,
            "rejected_unstable": self.rejected_unstable,
            "simulations": self.simulations,
            "generations": self.generations,
            "history": self.history,
            "budget": self.spec.budget,
            "seed": self.spec.seed,
            "wall_s": self.wall_s,
        }


def _worst(values: Sequence[float | None]) -> float | None:
    """Max, where None (the metric never came) is worse than any number."""
    if any(v is None for v in values):
        return None
    return max(v for v in values if v is not None) if values else None


def _damping_min(analysis: dict[str, Any]) -> float:
    """The least damping ratio of the closed loop's poles (every law's analysis reports it)."""
    return float(analysis["damping_min"])


def _round_gain(value: float) -> float:
    """Four significant digits: what a person would type, and the same gains map to the same runs."""
    return float(f"{value:.4g}")


class Scorer:
    """Scores gain sets: linear stability on every scenario first, then simulations, then the score.

    Score = objective × (1 + DEMAND_WEIGHT × Σ relative violations), the objective being the worst
    case over the scenarios of the chosen metric. With several plans the objective is the max over
    plans of that worst case divided by the controller's own preset's (so IAE of a step and of a
    sine, whose scales differ, weigh the same; max, so no plan is traded for the other).
    """

    def __init__(self, spec: TuneSpec, progress: Progress | None = None) -> None:
        spec.validate()
        self.spec = spec
        self.law = PRESETS[spec.controller].law
        self.bounds = search_space(spec.controller)
        self.scenarios = scenarios(spec.spread, spec.model, spec.plant)
        self.models = [linear_model(s.plant()) for s in self.scenarios]
        self.plans = [str(p["kind"]) for p in spec.plans]
        if len(set(self.plans)) != len(self.plans):
            raise ValueError("plan: each kind at most once")
        self.metric = OBJECTIVES[spec.objective]
        self.reference: dict[str, float] = dict.fromkeys(self.plans, 1.0)
        self.progress = progress
        self.candidates = 0
        self.evaluations = 0
        self.rejected_unstable = 0
        self.simulations = 0
        self.best: Scorecard | None = None

    # -- stability -------------------------------------------------------------------------------

    def linear_verdict(self, law: Law, gains: dict[str, Any]) -> tuple[bool, float | None]:
        """(stable and damped enough on every scenario, least damping ratio); stops at the first failure."""
        damping: list[float] = []
        for model in self.models:
            s = stability_of(law, gains, model)
            if not s:
                return True, None
            zeta = _damping_min(s)
            if not s["stable"] or zeta < self.spec.min_damping:
                return False, zeta
            damping.append(zeta)
        return True, min(damping)

    # -- simulation and scoring ------------------------------------------------------------------

    def _simulate(self, controller: str, gain_sets: list[dict[str, float]]) -> list[dict[str, list[dict[str, Any]]]]:
        """Every gain set on every plan and scenario in one batch per plan; [set][plan] → per-scenario metrics."""
        per_candidate = len(self.scenarios) * len(self.plans)
        out: list[dict[str, list[dict[str, Any]]]] = [{} for _ in gain_sets]
        for plan, kind in zip(self.spec.plans, self.plans, strict=True):
            study = Study(controller, plan, model=self.spec.model, plant=self.spec.plant,
                          noise_stream=self.spec.noise_stream, limit_rad=self.spec.limit_rad)  # fmt: skip
            points = [{**g, **s.point(), "seed": NOISE_SEED} for g in gain_sets for s in self.scenarios]
            tick = None if self.progress is None else (lambda n, p=self.progress: p(n / per_candidate))
            results = run_points(study, points, self.spec.executor, self.spec.workers, tick)
            self.simulations += len(points)
            n = len(self.scenarios)
            for i in range(len(gain_sets)):
                out[i][kind] = [scalar_metrics(r["metrics"]) for r in results[i * n : (i + 1) * n]]
        return out

    def card(
        self, name: str, gains: dict[str, Any], runs: dict[str, list[dict[str, Any]]], damping_min: float | None
    ) -> Scorecard:
        """The scorecard of simulated, linearly stable gains."""
        names = [s.name for s in self.scenarios]
        metrics: dict[str, dict[str, Any]] = {}
        for kind, per_scenario in runs.items():
            worst_case = {m: _worst([r.get(m) for r in per_scenario]) for m in WORST_METRICS}
            metrics[kind] = {"worst": worst_case, "scenarios": dict(zip(names, per_scenario, strict=True))}
        checks: list[DemandCheck] = []
        penalty = 0.0
        for d in self.spec.demands:
            kinds = [k for k in runs if k == "step" or d.metric not in STEP_METRICS]
            values = [(r.get(d.metric), f"{k}: {n}") for k in kinds for n, r in zip(names, runs[k], strict=True)]
            if not values:  # a step demand on a sine-only tune: nothing to check
                continue
            missing = [where for v, where in values if v is None]
            worst: float | None
            if missing:
                worst, where = None, missing[0]
            else:
                worst, where = max(((float(v), w) for v, w in values if v is not None), key=lambda t: t[0])
            penalty += d.violation(worst)
            checks.append(DemandCheck(d.text, d.metric, d.limit, worst, where, d.violation(worst) == 0.0))
        objective = 0.0
        for kind in runs:
            value = metrics[kind]["worst"][self.metric]
            objective = max(objective, REJECTED_SCORE if value is None else value / self.reference[kind])
        score = min(REJECTED_SCORE, objective * (1.0 + DEMAND_WEIGHT * penalty))
        return Scorecard(name, gains, True, damping_min, score, metrics, checks)

    def score_presets(self) -> list[Scorecard]:
        """The compared presets, scored the same way (simulated even when the analysis says unstable).

        The controller's own preset comes first; with several plans its worst-case objectives
        become the normalisation of every score.
        """
        cards: list[Scorecard] = []
        for name in PRESETS[self.spec.controller].tuned_against:
            _, g = resolve(name)
            gains = g.model_dump()
            stable, damping = self.linear_verdict(PRESETS[name].law, gains)
            runs = self._simulate(name, [{}])[0]
            if not cards and len(self.plans) > 1:
                for kind in self.plans:
                    ref = _worst([r.get(self.metric) for r in runs[kind]])
                    self.reference[kind] = ref if ref else 1.0
            card = self.card(name, gains, runs, damping)
            card.stable = stable
            cards.append(card)
        return cards

    def gains_of(self, x_log: npt.NDArray[np.float64]) -> dict[str, float]:
        """A point of the search space (log10 of the tuned gains) as rounded gains."""
        return {k: _round_gain(10.0**v) for k, v in zip(self.bounds, x_log, strict=True)}

    def __call__(self, x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Differential evolution's vectorized objective: x is (n_gains, S), returns S scores."""
        columns = np.atleast_2d(x.T) if x.ndim == 2 else x[np.newaxis, :]
        scores = np.full(columns.shape[0], REJECTED_SCORE)
        stable: list[tuple[int, dict[str, float], float | None]] = []
        for i, col in enumerate(columns):
            tuned = self.gains_of(col)
            _, g = resolve(self.spec.controller, tuned)
            ok, damping = self.linear_verdict(self.law, g.model_dump())
            if ok:
                stable.append((i, tuned, damping))
            else:
                self.rejected_unstable += 1
        self.candidates += columns.shape[0]
        if self.progress and len(stable) < columns.shape[0]:
            self.progress(columns.shape[0] - len(stable))
        if stable:
            runs = self._simulate(self.spec.controller, [t for _, t, _ in stable])
            self.evaluations += len(stable)
            for (i, tuned, damping), r in zip(stable, runs, strict=True):
                full = resolve(self.spec.controller, tuned)[1].model_dump()
                card = self.card("tuned", full, r, damping)
                scores[i] = card.score
                if self.best is None or card.score < self.best.score:
                    self.best = card
        return scores


def _initial_population(scorer: Scorer, size: int, seed: int) -> npt.NDArray[np.float64]:
    """The presets (clipped into the search ranges) first, then a Latin hypercube of the rest."""
    from scipy.stats import qmc

    lows = np.log10([b[0] for b in scorer.bounds.values()])
    highs = np.log10([b[1] for b in scorer.bounds.values()])
    rows: list[npt.NDArray[np.float64]] = []
    for name in (scorer.spec.controller, *PRESETS[scorer.spec.controller].tuned_against):
        gains = resolve(name)[1].model_dump()
        values = np.array([max(float(gains[k]), 1e-300) for k in scorer.bounds])
        row = np.clip(np.log10(values), lows, highs)
        if not any(np.array_equal(row, r) for r in rows):
            rows.append(row)
    rows = rows[:size]
    rest = size - len(rows)
    if rest > 0:
        unit = qmc.LatinHypercube(d=len(lows), seed=seed).random(rest)
        rows += list(lows + unit * (highs - lows))
    return np.array(rows)


def population_size(n_gains: int, budget: int) -> int:
    """Members per generation: 8 per gain, fewer for a small budget (at least 5, scipy's minimum)."""
    return max(5, min(8 * n_gains, budget // 6))


def tune(spec: TuneSpec, progress: Progress | None = None) -> TuneResult:
    """Search the gains; the presets are scored first, the same way, for the comparison."""
    from scipy.optimize import OptimizeResult, differential_evolution

    from app.experiments.plans import SinePlan
    from app.experiments.runner import simulate_plan

    t0 = time.perf_counter()
    scorer = Scorer(spec, progress)
    # Load the compiled engine here: each generation's pool forks from this process and inherits
    # it, instead of every fresh worker loading numba's cache again (≈ 0.3 s per generation).
    simulate_plan(SinePlan(duration_s=0.01), spec.controller)
    presets = scorer.score_presets()
    size = population_size(len(scorer.bounds), spec.budget)
    maxiter = spec.budget // size - 1
    init = _initial_population(scorer, size, spec.seed)
    history: list[float] = []

    def after_generation(intermediate_result: OptimizeResult) -> None:
        """Differential evolution's per-generation callback: keep the best score's history."""
        history.append(float(intermediate_result.fun))
        log.info("tune: generation %d, best score %.5g", len(history), intermediate_result.fun)

    bounds = [(math.log10(lo), math.log10(hi)) for lo, hi in scorer.bounds.values()]
    differential_evolution(
        scorer,
        bounds,
        init=init,
        maxiter=maxiter,
        rng=spec.seed,
        polish=False,
        updating="deferred",
        vectorized=True,
        callback=after_generation,
    )
    if scorer.best is None:
        raise ValueError("tune: every candidate was unstable on some scenario; widen the search or the spread")
    return TuneResult(
        spec=spec,
        tuned_gains=tuple(scorer.bounds),
        best=scorer.best,
        presets=presets,
        candidates=scorer.candidates,
        evaluations=scorer.evaluations,
        rejected_unstable=scorer.rejected_unstable,
        simulations=scorer.simulations,
        generations=len(history),
        history=history,
        wall_s=time.perf_counter() - t0,
    )


def gain_units(controller: str) -> dict[str, str]:
    """Each gain's unit, from its model's description (`…, N·m/rad.` → `N·m/rad`)."""
    fields = PRESETS[controller].gains_model.model_fields
    units = {k: (f.description or "").rsplit(", ", 1)[-1].rstrip(".") for k, f in fields.items()}
    return {k: re.sub(r"\s+\(.*\)$", "", u) for k, u in units.items()}  # drop a trailing remark
