"""Everything `softarm analyze` and the server's POST /api/analysis report for a controller, and the
verdict the stability gate judges gains by.

Model numbers of eqs. 6–8, the tuning rules, and the stability verdict of the controller's
linear loop with its gains: Hurwitz minors and poles for the cascades (Table 1), poles and
margins for the PID, the poles of the torque loop alone, and for each the loop as sampled
(app.analysis.sampled: the tick, the outer loop's hold, the velocity observer).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache
from typing import Any, TypeVar

import numpy as np

from app.analysis.linear import identify
from app.analysis.sampled import sampled_stability
from app.analysis.stability import cascade_stability, pid_stability, ultimate_gain_linear
from app.analysis.torque import torque_stability
from app.analysis.tuning import all_rules
from app.control.gains import resolve
from app.control.laws import LAW_NAMES, LAWS
from app.control.layout import Law
from drivers.params import JointParams

T = TypeVar("T")

ANALYSIS_ERRORS: tuple[type[Exception], ...] = (ValueError, ArithmeticError, np.linalg.LinAlgError)
"""What the analysis may raise for valid but extreme values (no phase crossover, an overflow): the
caller's one-line refusal naming the fields (CLI exit 2, REST 422, the gate's "no verdict")."""


def run_analysis(fn: Callable[..., T], *args: Any) -> T:
    """fn(*args) with numpy's overflow, invalid results and divisions by zero as errors.

    The one way every interface runs the analysis (CLI, REST, the gate), so the same gains get the
    same answer everywhere; a number computed through an overflow is no verdict to trust.
    (np.errstate is per thread: safe in the server's thread pool.)
    """
    with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
        return fn(*args)


def runs_gains(law: Law) -> bool:
    """Whether a law runs gains (off and the relay do not): such a law gets a verdict, or none is found."""
    return LAWS[law].runs_gains()


def stability_of(law: Law, gains: dict[str, Any], p: JointParams) -> dict[str, Any]:
    """The verdict on a law's linear loop with its gains (every key of its model); empty for a law
    that runs none.

    The continuous analysis and the loop as sampled; `stable` only when both are. Cached on the
    gains and the model: the panel analyses the gains an operator types, then applies the same ones.
    """
    return _stability_cached(law, tuple(sorted(gains.items())), p)


@lru_cache(maxsize=256)
def _stability_cached(law: Law, items: tuple[tuple[str, Any], ...], p: JointParams) -> dict[str, Any]:
    gains = dict(items)
    kind = LAWS[law].analysis
    if LAWS[law].cascade:
        verdict = cascade_stability(
            p, gains["Kp_pos"], gains["Ki_pos"], gains["Kp_tau"], gains["Ki_tau"], gains.get("Kd_pos", 0.0)
        ).model_dump()
    elif kind == "pid":
        verdict = pid_stability(p, gains["Kp"], gains["Ki"], gains["Kd"], gains["Tf"]).model_dump()
    elif kind == "p-only":
        verdict = pid_stability(p, gains["Kp"], 0.0, 0.0).model_dump()
    elif kind == "torque":
        verdict = torque_stability(p, gains["Kp_tau"], gains["Ki_tau"]).model_dump()
    else:
        return {}
    if kind == "adaptive-cascade":  # judged over the estimate's admissible range, frozen
        return {**verdict, **_over_the_estimates_range(gains, p, verdict["stable"])}
    sampled = sampled_stability(law, gains, p)
    return {**verdict, "stable": verdict["stable"] and sampled.stable, "sampled": sampled.model_dump()}


ESTIMATE_POINTS = 5
"""Points across the estimate's admissible range the adaptive loop is judged at (ends included)."""


def estimate_points(spread: float) -> list[float]:
    """The frozen estimates (A r² over the model's) the adaptive law's loop is judged at: evenly
    across its admissible range, both ends and the model itself (1) included."""
    if spread <= 0.0:
        return [1.0]
    return [float(a) for a in np.linspace(1.0 - spread, 1.0 + spread, ESTIMATE_POINTS)]


def _over_the_estimates_range(gains: dict[str, Any], p: JointParams, continuous: bool) -> dict[str, Any]:
    """The adaptive law's verdict: the sampled loop with the estimate frozen across its admissible
    range (the torque estimate's A r² φ off by the estimate's ratio while the plant is p), at
    estimate_points. `sampled` is the worst point; `estimate_range` says what was checked."""
    spread = float(gains["adapt_spread"])
    judged = {a: sampled_stability(Law.PI_MBPI_ADAPTIVE, gains, p, a_ratio=a) for a in estimate_points(spread)}
    checked = [{"A_ratio": a, "spectral_radius": s.spectral_radius, "stable": s.stable} for a, s in judged.items()]
    sampled = max(judged.values(), key=lambda s: s.spectral_radius)
    stable = continuous and all(s.stable for s in judged.values())
    range_doc = {"loop": "the cascade with the estimate of A r² frozen anywhere in its admissible range, on the "
                         "model in force as the plant", "spread": spread, "points": checked}  # fmt: skip
    return {"stable": stable, "sampled": sampled.model_dump(), "estimate_range": range_doc}


@lru_cache(maxsize=64)
def model_numbers(p: JointParams) -> dict[str, Any]:
    """What depends on the joint model alone (identification, ultimate gain, rules): cached.

    The panel asks for the analysis while an operator types; only the gains change then.
    """
    return {
        **identify(p).model_dump(),
        "ultimate_gain_linear": ultimate_gain_linear(p).model_dump(),
        "tuning": {name: rule.model_dump() for name, rule in all_rules(p).items()},
    }


def analyze(
    controller: str,
    gains: dict[str, Any] | None = None,
    p: JointParams | None = None,
    critical: tuple[float, float] | None = None,
) -> dict[str, Any]:
    """The analysis of the named controller (with gain overrides) on the joint model p.

    `critical` is a measured (K_crit, T_crit_s) for the Ziegler–Nichols rule; without it the
    rule uses the linear model's ultimate gain.
    """
    p = JointParams.model_validate(
        {k: v for k, v in (p or JointParams()).model_dump().items() if k in JointParams.model_fields}
    )
    spec, g = resolve(controller, gains)
    gd = g.model_dump()
    numbers = dict(model_numbers(p))
    if critical is not None:
        k_crit, t_crit = critical
        numbers["tuning"] = {name: r.model_dump() for name, r in all_rules(p, K_crit=k_crit, T_crit=t_crit).items()}
    return {
        "controller": spec.name,
        "law": LAW_NAMES[spec.law],
        "gains": gd,
        "model": p.model_dump(),
        **numbers,
        **stability_of(spec.law, gd, p),
    }
