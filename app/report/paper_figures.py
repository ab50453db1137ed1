"""The report's figures: the paper's Figs. 9/10, 12–14 and 17–20 redrawn from the runs, and a few more.

Drawing is app.report.figures' (panels, traces, the step construction); this module decides what
each figure shows.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from app.analysis import inflection_tangent, joint_step_response
from app.control.gains import resolve
from app.experiments.metrics import step_response_after
from app.experiments.plans import OpenLoopStepPlan
from app.paper import PAPER
from app.report import figures as fg
from app.report._markdown import num
from app.report.derived import Analysis
from app.report.runs import (
    EXPERIMENT_TITLES,
    LOAD_TEXT,
    MAIN_CONTROLLERS,
    PAPER_GAIN_CONTROLLERS,
    PIDS,
    SINE_TEXT,
    Array,
    Runs,
)
from drivers.params import JointParams

DP_LIMITS = (-JointParams().dp_max, JointParams().dp_max)
"""The command limit drawn on every Δp panel."""


def _deg_trace(label: str, c: dict[str, Array], key: str, color: str | None, ls: str = "-") -> fg.Trace:
    return fg.Trace(label, c["t_s"], np.degrees(c[key]), color=color, linestyle=ls)


def _ref_trace(c: dict[str, Array]) -> fg.Trace:
    return fg.Trace("reference", c["t_s"], np.degrees(c["reference_rad"]), color="black", linestyle="--", linewidth=1.0)


def _angle_panel(runs: Runs, experiment: str, controllers: Sequence[str], ghost: str | None = None) -> fg.Panel:
    """Reference and joint angles (deg); `ghost` adds the same controllers' runs of another
    experiment, dotted (e.g. the no-load steps under the load runs)."""
    traces = [_ref_trace(runs.ch(experiment, controllers[0]))]
    for name in controllers:
        traces.append(_deg_trace(name, runs.ch(experiment, name), "angle_rad", fg.controller_color(name)))
        if ghost is not None:
            label = f"{name}, {EXPERIMENT_TITLES[ghost]}"
            traces.append(_deg_trace(label, runs.ch(ghost, name), "angle_rad", fg.controller_color(name), ":"))
    return fg.Panel("joint angle φ (deg)", traces)


def _error_panel(runs: Runs, experiment: str, controllers: Sequence[str]) -> fg.Panel:
    traces = []
    for name in controllers:
        c = runs.ch(experiment, name)
        e = np.degrees(c["reference_rad"] - c["angle_rad"])
        traces.append(fg.Trace(name, c["t_s"], e, color=fg.controller_color(name)))
    return fg.Panel("tracking error φ_ref − φ (deg)", traces, hlines=(0.0,))


def _dp_panel(runs: Runs, experiment: str, controllers: Sequence[str]) -> fg.Panel:
    traces = [
        fg.Trace(
            name,
            runs.ch(experiment, name)["t_s"],
            runs.ch(experiment, name)["dp_cmd_kgcm2"],
            color=fg.controller_color(name),
            linewidth=0.9,
        )
        for name in controllers
    ]
    return fg.Panel("Δp command (kg/cm²)", traces, hlines=DP_LIMITS)


def _torque_panel(runs: Runs, controller: str) -> fg.Panel:
    c = runs.ch("torque-step", controller)
    t = c["t_s"]
    g = resolve(controller)[1].model_dump()
    return fg.Panel(
        "joint torque τ (N·m)",
        [
            fg.Trace("reference τ_ref", t, c["torque_ref_nm"], color="black", linestyle="--", linewidth=1.0),
            fg.Trace("measured (force sensors)", t, c["torque_meas_nm"], color="tab:blue", linewidth=1.0),
            fg.Trace("estimated (eq. 3 model)", t, c["torque_est_nm"], color="tab:red", linewidth=1.0),
        ],
        title=f"{controller}: K_P,T = {num(g['Kp_tau'])}, K_I,T = {num(g['Ki_tau'])}",
    )


def _fig9(out: Path, a: Analysis, runs: Runs) -> Path:
    """Fig. 9/10: eq. 8's step response with its inflection tangent; the simulator's beside it."""
    dp9 = PAPER.step_dp_kgcm2.value
    sr = joint_step_response(a.p, dp9, t_end_s=0.25, n=2501)
    t9, y9 = np.asarray(sr.time_s), np.asarray(sr.angle_rad)
    plan = OpenLoopStepPlan()
    c = runs.ch("open-loop-step", "off")
    ts, y, y_final = step_response_after(c["t_s"], c["angle_rad"], plan.step_at_s)
    return fg.step_construction_figure(
        out / "fig09_joint_step.png",
        "Fig. 9/10: step response of the joint, inflection tangent, T_L and T_A",
        [
            fg.StepConstruction(
                f"eq. 8 (joint only), Δp = {num(dp9)} kg/cm²",
                t9,
                y9,
                sr.final_angle_rad,
                inflection_tangent(t9, y9, sr.final_angle_rad),
                "φ (rad)",
            ),
            fg.StepConstruction(
                f"simulator, open loop (PCU + muscles), Δp = {num(plan.dp_kgcm2)} kg/cm²",
                ts,
                y,
                y_final,
                inflection_tangent(ts, y, y_final),
                "φ − φ(0) (rad)",
            ),
        ],
    )


def _fig_critical(out: Path, runs: Runs) -> Path:
    m = runs.met("critical-gain", "p-only")
    c = runs.ch("critical-gain", "p-only")
    return fg.time_series_figure(
        out / "fig_critical_gain.png",
        f"Ziegler–Nichols experiment on the simulator: P-only at K_crit = {num(m['K_crit'])} (kg/cm²)/rad",
        [
            fg.Panel("joint angle φ (deg)", [_ref_trace(c), _deg_trace("angle", c, "angle_rad", "tab:blue")]),
            fg.Panel(
                "Δp command (kg/cm²)",
                [fg.Trace("Δp", c["t_s"], c["dp_cmd_kgcm2"], color="tab:blue")],
                hlines=DP_LIMITS,
            ),
        ],
    )


DrawFigure = Callable[[Path, Analysis, Runs], Path]
"""Draws one figure of the report into a directory and returns its path."""


def _load_text(runs: Runs) -> str:
    return f"{LOAD_TEXT} (J = {num(float(runs.ch('load', 'pid-zn')['inertia_kgm2'].max()))} kg·m²)"


def _series(name: str, title: Callable[[Runs], str], panels: Callable[[Runs], list[fg.Panel]]) -> DrawFigure:
    """A stacked time-series figure saved as `name`.png, its title and panels drawn from the runs."""
    return lambda out, a, runs: fg.time_series_figure(out / f"{name}.png", title(runs), panels(runs))


def _titled(title: str) -> Callable[[Runs], str]:
    """A figure title that may name the load of (c) as {load}."""
    return lambda runs: title.format(load=_load_text(runs))


def _experiments_abc(
    keys: tuple[str, str, str], files: tuple[str, str, str], titles: tuple[str, str, str], cs: Sequence[str]
) -> dict[str, DrawFigure]:
    """Experiments (a), (b), (c) for some controllers: the steps with Δp, the sine with the error,
    the load steps (dotted: without load) with Δp. A title may name the load, {load}."""
    panels: tuple[Callable[[Runs], list[fg.Panel]], ...] = (
        lambda runs: [_angle_panel(runs, "step", cs), _dp_panel(runs, "step", cs)],
        lambda runs: [_angle_panel(runs, "sine", cs), _error_panel(runs, "sine", cs)],
        lambda runs: [_angle_panel(runs, "load", cs, ghost="step"), _dp_panel(runs, "load", cs)],
    )
    return {
        key: _series(file, _titled(title), panel)
        for key, file, title, panel in zip(keys, files, titles, panels, strict=True)
    }


MB = ("pi-mbpi", "pi-pi")
"""The model-based cascade and its force-sensor twin, drawn together in Figs. 18–20."""

FIGURES: dict[str, DrawFigure] = {
    "fig09": _fig9,
    **_experiments_abc(
        ("fig12", "fig13", "fig14"),
        ("fig12_pid_step", "fig13_pid_sine", "fig14_pid_load"),
        (
            "Fig. 12: step response, PID (ZN and CHR)",
            f"Fig. 13: PID on the sine reference {SINE_TEXT}",
            "Fig. 14: PID step response with {load}",
        ),
        PIDS,
    ),
    "fig17": _series(
        "fig17_torque_step",
        lambda runs: "Fig. 17: inner torque loop, joint clamped, torque steps",
        lambda runs: [_torque_panel(runs, "pi-mbpi"), _torque_panel(runs, "pi-mbpi-paper")],
    ),
    **_experiments_abc(
        ("fig18", "fig19", "fig20"),
        ("fig18_mbpi_step", "fig19_mbpi_sine", "fig20_mbpi_load"),
        (
            "Fig. 18: step response, PI-MBPI (and PI-PI), retuned defaults",
            "Fig. 19: PI-MBPI (and PI-PI) on the sine reference",
            "Fig. 20: PI-MBPI (and PI-PI) step response with {load}",
        ),
        MB,
    ),
    "sine_all": _series(
        "fig_sine_compare",
        lambda runs: f"Experiment (b): all four controllers on {SINE_TEXT}",
        lambda runs: [_angle_panel(runs, "sine", MAIN_CONTROLLERS), _error_panel(runs, "sine", MAIN_CONTROLLERS)],
    ),
    "paper_vs_retuned": _series(
        "fig_paper_vs_retuned",
        lambda runs: "Experiment (a): the paper's cascade gains vs the retuned defaults",
        lambda runs: [
            _angle_panel(runs, "step", (*PAPER_GAIN_CONTROLLERS, *MB)),
            _dp_panel(runs, "step", (*PAPER_GAIN_CONTROLLERS, "pi-mbpi")),
        ],
    ),
    "critical": lambda out, a, runs: _fig_critical(out, runs),
}
"""Every figure of the report by short name, in the order they are drawn."""

N_FIGURES = len(FIGURES)


def make_figures(out: Path, a: Analysis, runs: Runs, done: Callable[[str], None] | None = None) -> dict[str, Path]:
    """Draw every figure into `out`; their paths by short name. `done` is called after each one."""
    paths: dict[str, Path] = {}
    for key, draw in FIGURES.items():
        paths[key] = draw(out, a, runs)
        if done is not None:
            done(f"figure {key}")
    return paths
