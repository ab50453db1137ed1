"""Section "The inner torque loop (Fig. 17)": the clamped torque steps, their T_T and 90 % times,
and the same loop as a linear system."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from app.paper import PAPER
from app.report._markdown import image, num, table
from app.report.derived import Analysis
from app.report.runs import TORQUE_CONTROLLERS, Runs

EXACT_NOTE = (
    "With the joint clamped at φ = 0 the fitted Bridgestone muscles are exactly linear in Δp, so the "
    "model torque and the measured torque differ only by sensor noise (the same noise in every run: "
    "same seed): this experiment cannot reveal a model error."
)


def _same_feedback(runs: Runs) -> bool:
    """Whether PI-PI's torque steps are sample for sample PI-MBPI's (both gain sets)."""
    return all(
        np.array_equal(runs.ch("torque-step", x)["torque_meas_nm"], runs.ch("torque-step", y)["torque_meas_nm"])
        for x, y in (("pi-pi", "pi-mbpi"), ("pi-pi-paper", "pi-mbpi-paper"))
    )


def section_torque(a: Analysis, runs: Runs, figs: dict[str, Path]) -> str:
    rows = []
    for c in TORQUE_CONTROLLERS:
        m = runs.met("torque-step", c)
        rows.append(
            [
                c,
                num(m["T_T_s"]),
                ", ".join(num(v) for v in m["T_T_per_step_s"]),
                ", ".join(num(v) for v in m["t90_per_step_s"]),
                num(m["overshoot_pct"]),
                num(m["torque_model_error_rms_nm"]),
            ]
        )
    note = (
        "The PI-PI and PI-MBPI rows are identical: in torque mode the project's inner loop always feeds "
        "back the model torque (eq. 3), so the PI-PI torque step does not test the force-sensor loop."
        if _same_feedback(runs)
        else "PI-PI feeds back the measured torque, PI-MBPI the model torque."
    )
    lin = a.inner_linear
    lin_rows = [
        [c, num(v.T_T_s), num(v.t90_s), num(v.overshoot_pct), num(runs.met("torque-step", c)["T_T_s"])]
        for c, v in lin.items()
    ]
    tt_paper = lin["pi-mbpi-paper"].T_T_s
    P = PAPER
    linear_note = (
        "The same loop as a linear system (PI → PCU lag T_C → B r, no saturation) predicts the simulator's "
        f"paper-gain T_T: with K_P,T = {P.Kp_tau.printed}, K_I,T = {P.Ki_tau.printed} and T_C = {num(a.p.T_C)} s "
        f"its poles are underdamped and T_T = {num(tt_paper)} s, {num(tt_paper / P.T_T_s.value, 2)}× the paper's "
        f"{P.T_T_s.printed} s. A first-order {P.T_T_s.printed} s loop is not reachable with these gains behind a "
        f"{P.T_C_s.printed} s PCU: the paper's T_T does not follow from its own T_C and inner gains (its Fig. 17 "
        "may have had a faster PCU than the quoted worst case). The retuned loop is slower on the big step than "
        "its linear prediction because Δp saturates."
    )
    return "\n\n".join(
        [
            "## The inner torque loop (Fig. 17)",
            image(
                figs["fig17"], "Fig. 17: torque steps with the joint clamped: reference, measured and estimated torque"
            ),
            table(
                [
                    "controller",
                    "T_T (s)",
                    "T_T per step (s)",
                    "90 % reached after (s)",
                    "overshoot (%)",
                    "RMS model − measured torque (N·m)",
                ],
                rows,
            ),
            note,
            table(
                ["controller", "linear T_T (s)", "linear 90 % time (s)", "linear overshoot (%)", "simulator T_T (s)"],
                lin_rows,
            ),
            linear_note,
            EXACT_NOTE,
        ]
    )
