"""What the report computes beside its saved runs: eqs. 6–8, the tuning rules, Table 1's loop,
the linear inner loop, and a few unsaved diagnostic runs (critical gain variants, noise-free chatter).

Every number comes from the project's analysis functions and the service; the paper's inputs
(the rules fed with its own K_crit, T_crit, T_L, T_A, K_J; the B its matrix implies) come from
app.paper.PAPER.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from app.analysis import (
    CascadeStability,
    Gains,
    Identification,
    UltimateGain,
    all_rules,
    cascade_stability,
    chien_hrones_reswick,
    identify,
    ultimate_gain_linear,
    ziegler_nichols,
)
from app.analysis.torque import InnerLoopLinear, inner_loop_linear
from app.control.gains import resolve
from app.experiments.critical import CriticalGain, find_critical_gain
from app.experiments.plans import CriticalGainPlan, SinePlan
from app.experiments.service import run_experiment
from app.paper import PAPER
from app.report.runs import POSITION_CONTROLLERS
from drivers.params import JointParams
from drivers.sim.params import BridgestoneFit, PlantParams, fit_bridgestone

log = logging.getLogger(__name__)

T_C_BEST_S = 0.08
"""The best-case PCU lag of the damping table (softarm's assumption; the paper's 0.17 s is the worst)."""

GRID_J = (PAPER.J.value, PAPER.J_load.value)
GRID_TC = (T_C_BEST_S, PAPER.T_C_s.value)
"""The plant range (J without and with load, T_C best and worst case) of the damping table."""

CRITICAL_STEPS_RAD = (0.02, 0.2)
"""Other step sizes for the critical-gain experiment (the plan's default is 0.05 rad)."""

INNER_LOOP_CONTROLLERS = ("pi-mbpi", "pi-mbpi-paper")
"""Whose clamped inner loop the report also solves as a linear system."""

ANALYSIS_STEPS = 1 + 1 + len(CRITICAL_STEPS_RAD) + len(POSITION_CONTROLLERS)
"""How many times `analyse` reports progress: the linear models, each critical-gain search, each chatter run."""


@dataclass(frozen=True)
class GridPoint:
    """Least damping ratio of the linear cascade at one (J, T_C), paper gains and retuned."""

    J: float
    T_C: float
    paper: CascadeStability
    retuned: CascadeStability


@dataclass(frozen=True)
class Analysis:
    """Everything the report computes from the models rather than from a saved run."""

    p: JointParams
    p_implied: JointParams
    ident: Identification
    ident_implied: Identification
    ultimate: UltimateGain
    ultimate_implied: UltimateGain
    zn_paper_inputs: Gains
    chr_paper_inputs: Gains
    zn_linear: Gains
    chr_model: Gains
    hurwitz: dict[tuple[float, float], CascadeStability]
    grid: list[GridPoint]
    critical_frictionless: CriticalGain
    critical_by_step: dict[float, CriticalGain]
    inner_linear: dict[str, InnerLoopLinear]
    chatter_noise_free: dict[str, float]
    fit: BridgestoneFit
    plant: PlantParams


def chatter_without_noise(controllers: Sequence[str], seed: int, done: Callable[[str], None]) -> dict[str, float]:
    """Δp chatter on (b) with the pressure and force sensor noise off (unsaved diagnostic runs)."""
    quiet = PlantParams(pressure_noise=0.0, force_noise=0.0)
    out: dict[str, float] = {}
    for c in controllers:
        out[c] = run_experiment(SinePlan(), c, plant=quiet, seed=seed, save=False).metrics["dp_chatter_kgcm2"]
        done(f"chatter without sensor noise · {c}")
    return out


def cascade_gains(controller: str) -> dict[str, float]:
    """The validated gains of a cascade preset, for cascade_stability."""
    g = resolve(controller)[1].model_dump()
    return {k: float(g[k]) for k in ("Kp_pos", "Ki_pos", "Kp_tau", "Ki_tau", "Kd_pos")}


def loop_stability(p: JointParams, controller: str) -> CascadeStability:
    """Hurwitz analysis (Table 1) of a cascade preset's linear loop on the joint p."""
    g = cascade_gains(controller)
    return cascade_stability(p, g["Kp_pos"], g["Ki_pos"], g["Kp_tau"], g["Ki_tau"], g["Kd_pos"])


def _critical_by_step(seed: int, done: Callable[[str], None]) -> dict[float, CriticalGain]:
    out: dict[float, CriticalGain] = {}
    for step in CRITICAL_STEPS_RAD:
        out[step] = find_critical_gain(CriticalGainPlan(step_rad=step), seed=seed)
        done(f"critical gain, step {step} rad")
    return out


def analyse(seed: int, done: Callable[[str], None] | None = None) -> Analysis:
    """The model-side numbers: eqs. 6–8, section 3.3, the tuning rules, Table 1's loop.

    `done` is called ANALYSIS_STEPS times, after each part, with what was done.
    """
    tick = done or (lambda what: None)
    p = JointParams()
    p_implied = JointParams(B=PAPER.B_implied.value)
    rules = all_rules(p)
    hurwitz = {
        (b, j): loop_stability(JointParams(B=b, J=j), "pi-mbpi-paper")
        for b in (PAPER.B_implied.value, p.B)
        for j in GRID_J
    }
    grid = [
        GridPoint(
            j,
            tc,
            loop_stability(JointParams(J=j, T_C=tc), "pi-mbpi-paper"),
            loop_stability(JointParams(J=j, T_C=tc), "pi-mbpi"),
        )
        for j in GRID_J
        for tc in GRID_TC
    ]
    inner_linear = {
        c: inner_loop_linear(p, g["Kp_tau"], g["Ki_tau"]) for c in INNER_LOOP_CONTROLLERS for g in (cascade_gains(c),)
    }
    tick("linear models, stability, tuning rules")
    critical_frictionless = find_critical_gain(plant=PlantParams(hysteresis=0.0), seed=seed)
    tick("critical gain without friction")
    return Analysis(
        p=p,
        p_implied=p_implied,
        ident=identify(p),
        ident_implied=identify(p_implied),
        ultimate=ultimate_gain_linear(p),
        ultimate_implied=ultimate_gain_linear(p_implied),
        # The paper's own inputs through the classic rules (the paper's arithmetic, NOTES item 5).
        zn_paper_inputs=ziegler_nichols(PAPER.K_crit.value, PAPER.T_crit_s.value),
        chr_paper_inputs=chien_hrones_reswick(PAPER.T_L_s.value, PAPER.T_A_s.value, PAPER.K_J.value),
        zn_linear=rules["zn-pid"],
        chr_model=rules["chr-setpoint-0-pid"],
        hurwitz=hurwitz,
        grid=grid,
        critical_frictionless=critical_frictionless,
        critical_by_step=_critical_by_step(seed, tick),
        inner_linear=inner_linear,
        chatter_noise_free=chatter_without_noise(POSITION_CONTROLLERS, seed, tick),
        fit=fit_bridgestone(p),
        plant=PlantParams(),
    )
