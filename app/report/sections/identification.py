"""Section "Identification (Figs. 9, 10) and the Ziegler–Nichols experiment": T_L, T_A and K_crit
from eq. 8, the linear model and the simulator."""

from __future__ import annotations

from pathlib import Path

from app.experiments.plans import CriticalGainPlan
from app.paper import PAPER
from app.report._markdown import image, num, printed, table
from app.report.derived import Analysis
from app.report.runs import Runs

CRITICAL_NOTE = (
    "On the simulator the P-only loop's oscillation does not appear at the linear ultimate gain: the "
    "friction damps small swings, so the bisection finds the gain at which the oscillation grows into a "
    f"saturated (±{PAPER.dp_max_kgcm2.printed} kg/cm²) limit cycle, and that gain depends on the size of the "
    "starting step (rows above; unsaved diagnostic runs). T_crit is the limit cycle's period. Without friction the "
    "experiment recovers the linear model's K_crit."
)


def section_identification(a: Analysis, runs: Runs, figs: dict[str, Path]) -> str:
    ol = runs.met("open-loop-step", "off")
    crit = runs.met("critical-gain", "p-only")
    rows = [
        ["eq. 8 (identify)", num(a.ident.T_L_s), num(a.ident.T_A_s), num(a.ident.TL_over_TA), num(a.ident.K_J)],
        [
            "simulator, open-loop Δp step",
            num(ol["T_L_s"]),
            num(ol["T_A_s"]),
            num(ol["TL_over_TA"]),
            num(ol["K_rad_per_kgcm2"]),
        ],
    ]
    crow = [
        ["paper", printed(PAPER.K_crit), printed(PAPER.T_crit_s)],
        ["linear PCU × joint (ultimate_gain_linear)", num(a.ultimate.K_crit), num(a.ultimate.T_crit_s)],
        ["simulator (find_critical_gain, saved run)", num(crit["K_crit"]), num(crit["T_crit_s"])],
        [
            "simulator without friction (hysteresis = 0)",
            num(a.critical_frictionless.K_crit),
            num(a.critical_frictionless.T_crit_s),
        ],
        *(
            [
                f"simulator, step {num(step)} rad instead of {num(CriticalGainPlan().step_rad)}",
                num(f.K_crit),
                num(f.T_crit_s),
            ]
            for step, f in a.critical_by_step.items()
        ),
    ]
    return "\n\n".join(
        [
            "## Identification (Figs. 9, 10) and the Ziegler–Nichols experiment",
            image(
                figs["fig09"],
                "Fig. 9/10: eq. 8's step response (left) and the simulator's open-loop step "
                "(right), with the inflection tangent, T_L and T_A",
            ),
            table(["source", "T_L (s)", "T_A (s)", "T_L/T_A", "static gain (rad per kg/cm²)"], rows),
            "The simulator's open-loop step includes the pressure control unit's lag (T_C = "
            f"{num(a.p.T_C)} s), which eq. 8 leaves out: its T_L is {num(ol['T_L_s'] / a.ident.T_L_s, 2)}× and "
            f"its T_A {num(ol['T_A_s'] / a.ident.T_A_s, 2)}× eq. 8's, so their ratio happens to stay close. "
            "The paper's T_L, T_A (and so its CHR gains) are eq. 8's, without the PCU.",
            image(
                figs["critical"],
                "The P-only loop at the simulator's critical gain: the oscillation grows into a saturated limit cycle",
            ),
            table(["source", "K_crit ((kg/cm²)/rad)", "T_crit (s)"], crow),
            CRITICAL_NOTE,
        ]
    )
