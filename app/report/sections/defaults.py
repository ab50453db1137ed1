"""Section "Why the defaults differ from the paper's gains": the paper's cascade barely damped,
the retuned loop over the plant's range, the runs side by side, and the chatter it costs."""

from __future__ import annotations

import math
from pathlib import Path

from app.analysis import CascadeStability
from app.control.gains import RETUNED_CASCADE
from app.experiments.metrics import peak_to_peak
from app.paper import PAPER
from app.report._markdown import image, num, pct, table, yes_no
from app.report.derived import GRID_J, Analysis
from app.report.runs import CASCADES, EXPERIMENT_TITLES, POSITION_CONTROLLERS, POSITION_EXPERIMENTS, Runs
from app.report.sections.experiments import METRIC_HEADER, metrics_row

SWING_WINDOW_S = (4.5, 5.5)
"""The last second before (a)'s third step: where a loop should have come to rest."""


def _pole_rows(s: CascadeStability) -> list[list[str]]:
    rows = []
    for re, im in s.poles:
        if im < 0.0:
            continue
        w = math.hypot(re, im)
        rows.append([f"{num(re)} ± {num(im)}j" if im > 0 else num(re), num(w), num(-re / w if w else 0.0)])
    return rows


def _swing_deg(runs: Runs, controller: str) -> float:
    c = runs.ch("step", controller)
    return math.degrees(peak_to_peak(c["t_s"], c["angle_rad"], *SWING_WINDOW_S))


def section_defaults(a: Analysis, runs: Runs, figs: dict[str, Path]) -> str:
    p, P = a.p, PAPER
    paper_loop = a.hurwitz[(p.B, GRID_J[0])]
    implied_loop = a.hurwitz[(P.B_implied.value, GRID_J[0])]
    grid_rows = [
        [
            num(g.J),
            num(g.T_C),
            num(g.paper.damping_min),
            yes_no(g.paper.stable),
            num(g.retuned.damping_min),
            yes_no(g.retuned.stable),
        ]
        for g in a.grid
    ]
    retuned_min = min(g.retuned.damping_min for g in a.grid)
    cmp_rows = [
        [f"{c} {EXPERIMENT_TITLES[e]}", *metrics_row(c, runs.met(e, c), e)[1:]]
        for e in POSITION_EXPERIMENTS
        for c in CASCADES
    ]
    chatter_rows = [
        [
            c,
            num(runs.met("sine", c)["dp_chatter_kgcm2"]),
            num(a.chatter_noise_free[c]),
            pct(runs.met("sine", c)["saturation_fraction"]),
        ]
        for c in POSITION_CONTROLLERS
    ]
    swing = {c: _swing_deg(runs, c) for c in CASCADES}
    t0, t1 = SWING_WINDOW_S
    g = RETUNED_CASCADE
    paper_gains = (
        f"K_P,P = {num(P.Kp_pos.value)}, K_I,P = {num(P.Ki_pos.value)}, "
        f"K_P,T = {num(P.Kp_tau.value)}, K_I,T = {num(P.Ki_tau.value)}"
    )
    return "\n\n".join(
        [
            "## Why the defaults differ from the paper's gains",
            f"With the paper's raw cascade gains ({paper_gains}) the linear loop "
            "of Table 1 is Hurwitz-stable but has a barely damped pole pair: least damping ratio "
            f"{num(paper_loop.damping_min)} with the printed B = {num(p.B, 4)} "
            f"({num(implied_loop.damping_min)} with B = {num(P.B_implied.value, 4)}). Poles (cascade_stability, "
            f"J = {P.J.printed}, T_C = {P.T_C_s.printed}):",
            table(["pole (1/s)", "|p| (rad/s)", "ζ"], _pole_rows(paper_loop)),
            "On the simulator that shows as large overshoot on the steps, beyond Demand 3's "
            f"{P.overshoot_max_pct.printed} %:",
            image(figs["paper_vs_retuned"], "Experiment (a): the paper's cascade gains against the retuned defaults"),
            table(["run", *METRIC_HEADER[1:]], cmp_rows),
            f"The retuned defaults (RETUNED_CASCADE: K_P,P = {num(g['Kp_pos'])}, K_I,P = {num(g['Ki_pos'])}, "
            f"Kd_pos = {num(g['Kd_pos'])} N·m·s/rad, K_P,T = {num(g['Kp_tau'])}, K_I,T = {num(g['Ki_tau'])}, "
            f"ff = {num(g['ff'])}) make the inner loop stiffer, add outer velocity feedback for damping, and feed "
            "the reference forward through the model (eqs. 3–5 inverted, with the PCU lag inverted by the "
            "reference's next derivative). Least damping ratio of the linear loop over the plant's range "
            f"(minimum {num(retuned_min)}):",
            table(["J (kg·m²)", "T_C (s)", "ζ_min paper gains", "stable", "ζ_min retuned", "stable"], grid_rows),
            "The feedforward is computed from the reference alone, so it adds no feedback path: the closed "
            "loop's poles, and so the Hurwitz analysis above, are those of the feedback gains alone.",
            f"Peak-to-peak swing of the angle in the last second before the third step ({num(t0)}–{num(t1)} s) "
            "of (a): "
            + ", ".join(f"{c} {num(v)}°" for c, v in swing.items())
            + ". With the paper's gains the PI-PI loop does not come to rest between the steps.",
            "The price is chatter of the Δp command: the stiffer inner loop and the velocity feedback pass the "
            "encoder's quantisation and the sensors' noise to the valves. Standard deviation of the per-tick "
            "Δp increments on (b), as run and with the pressure and force sensor noise off (unsaved diagnostic "
            "runs; what remains is the encoder's quantisation):",
            table(
                ["controller", "std of per-tick Δp change (kg/cm²)", "same, sensor noise off", "Δp saturated (%)"],
                chatter_rows,
            ),
        ]
    )
