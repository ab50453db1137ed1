"""Sections "Experiment (a), (b), (c)": figures, the metrics table of each, the sine's per-period
bias and what the load changes; also the metrics row the defaults section reuses."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from app.experiments.metrics import mean_per_period
from app.experiments.plans import SinePlan
from app.report._markdown import deg, delta, image, num, pct, table
from app.report.runs import LOAD_TEXT, POSITION_CONTROLLERS, SINE_TEXT, Runs

METRIC_HEADER = [
    "controller",
    "rise (s)",
    "overshoot (%)",
    "settling (s)",
    "steady-state e (deg)",
    "max abs e (deg)",
    "RMS e (deg)",
    "phase lag (deg)",
    "Δp saturated (%)",
]

METRIC_NOTE = (
    "Step metrics are the worst of the three steps (rise 10–90 %, settling into ±2 % of the step, "
    "n/s: not settled before the next step); errors are over the whole run; phase lag is the fitted "
    "sinusoid's (positive: the joint lags)."
)

PAPER_SAW_LOAD: dict[str, str] = {
    "pid-zn": "oscillating after the step (Fig. 14)",
    "pid-chr": "oscillating after the step (Fig. 14)",
    "pi-pi": "not tested",
    "pi-mbpi": "overshoot, accepted (Fig. 20; with the paper's gains)",
    "pi-pi-paper": "not tested",
    "pi-mbpi-paper": "overshoot, accepted (Fig. 20)",
}
"""What the paper reports for each controller with the load (section 4)."""


def _settle(m: dict[str, Any], experiment: str) -> str:
    if experiment in ("step", "load") and m["settling_time_s"] is None:
        return "n/s"
    return num(m["settling_time_s"])


def metrics_row(name: str, m: dict[str, Any], experiment: str) -> list[str]:
    """One run's row under METRIC_HEADER."""
    return [
        name,
        num(m["rise_time_s"]),
        num(m["overshoot_pct"]),
        _settle(m, experiment),
        deg(m["steady_state_error_rad"]),
        deg(m["max_abs_error_rad"]),
        deg(m["rms_error_rad"]),
        num(m["phase_lag_deg"]),
        pct(m["saturation_fraction"]),
    ]


def metrics_table(runs: Runs, experiment: str, controllers: Sequence[str]) -> str:
    """The metrics of one experiment, a row per controller."""
    return table(METRIC_HEADER, [metrics_row(c, runs.met(experiment, c), experiment) for c in controllers])


def sine_bias_text(runs: Runs, controllers: Sequence[str]) -> str:
    """Mean tracking error per period of the reference on (b): a slowly decaying bias shows up here."""
    plan = SinePlan()
    period_s = 2.0 * math.pi / plan.omega_rad_s
    rows = []
    for c in controllers:
        d = runs.ch("sine", c)
        means = mean_per_period(d["t_s"], np.degrees(d["reference_rad"] - d["angle_rad"]), period_s)
        rows.append([c, *(num(v) for v in means)])
    n = len(rows[0]) - 1
    return "\n\n".join(
        [
            "Mean tracking error per period of the reference (deg):",
            table(["controller", *(f"period {k + 1}" for k in range(n))], rows),
            "The reference starts moving (φ̇_ref(0) = "
            f"{num(plan.amplitude_rad * plan.omega_rad_s)} rad/s) with the joint at rest, so every controller "
            "starts behind; a bias that decays only slowly would show here as a mean error that shrinks "
            "period by period. The cascades' bumpless start sets only the inner integrator (Δp continuous) and "
            "starts the outer integrator at zero, so no start-up bias has to bleed off through the slow outer "
            "integral.",
        ]
    )


def load_change_table(runs: Runs, controllers: Sequence[str]) -> str:
    """Overshoot and settling of each controller without (a) and with (c) the load, and the paper's verdict."""
    rows = []
    for c in controllers:
        ma, mc = runs.met("step", c), runs.met("load", c)
        rows.append(
            [
                c,
                num(ma["overshoot_pct"]),
                num(mc["overshoot_pct"]),
                delta(ma["overshoot_pct"], mc["overshoot_pct"]),
                _settle(ma, "step"),
                _settle(mc, "load"),
                delta(ma["settling_time_s"], mc["settling_time_s"]),
                PAPER_SAW_LOAD[c],
            ]
        )
    return table(
        [
            "controller",
            "overshoot (a) (%)",
            "overshoot (c) (%)",
            "Δ",
            "settling (a) (s)",
            "settling (c) (s)",
            "Δ (s)",
            "the paper saw",
        ],
        rows,
    )


def section_experiments(runs: Runs, figs: dict[str, Path]) -> str:
    """Experiments (a), (b), (c): their figures and metrics for every position controller."""
    all_c = POSITION_CONTROLLERS
    return "\n\n".join(
        [
            "## Experiment (a): steps (Figs. 12, 18)",
            image(figs["fig12"], "Fig. 12: PID-ZN and PID-CHR on the steps 0 → 0.4 → −0.4 → 0 rad"),
            image(figs["fig18"], "Fig. 18: PI-MBPI and PI-PI (retuned defaults) on the same steps"),
            metrics_table(runs, "step", all_c),
            METRIC_NOTE,
            f"## Experiment (b): sine {SINE_TEXT} (Figs. 13, 19)",
            image(figs["fig13"], "Fig. 13: PID-ZN and PID-CHR on the sine"),
            image(figs["fig19"], "Fig. 19: PI-MBPI and PI-PI on the sine"),
            image(figs["sine_all"], "All four controllers on the sine, with the tracking error"),
            metrics_table(runs, "sine", all_c),
            sine_bias_text(runs, all_c),
            f"## Experiment (c): steps with {LOAD_TEXT} (Figs. 14, 20)",
            image(figs["fig14"], "Fig. 14: PID with the load (dotted: the same controller without load)"),
            image(figs["fig20"], "Fig. 20: PI-MBPI and PI-PI with the load (dotted: without load)"),
            metrics_table(runs, "load", all_c),
            "### From (a) to (c): what the load changes",
            load_change_table(runs, all_c),
        ]
    )
