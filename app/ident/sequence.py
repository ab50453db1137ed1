"""The identification sequence a calibration runs on the rig: which plans, in which order.

One definition for the server's sequence (the panel, `softarm calibrate`) and for the docs:
the PCU steps, a multisine for the joint, the static ladder, and a shorter multisine held out
for validation. `quick` is the same shape in about 20 s of rig time (a bring-up check, a test).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from app.experiments.plans import MultisinePlan, PcuStepsPlan, Plan, StaticLadderPlan

Role = Literal["fit", "validation"]


@dataclass(frozen=True)
class Stage:
    """One run of the sequence: its name, its plan, and whether it is fitted from or held out."""

    name: str
    plan: Plan
    role: Role


def sequence(quick: bool = False) -> tuple[Stage, ...]:
    """The stages in order (the standard one: about 85 s of rig time; quick: about 20 s)."""
    if quick:
        return (
            Stage("pcu-steps", PcuStepsPlan(levels_kgcm2=[0.5, -0.5, 1.0, -1.0], hold_s=0.4), "fit"),
            Stage("multisine", MultisinePlan(duration_s=10.0, n_freqs=16), "fit"),
            Stage("validation multisine", MultisinePlan(duration_s=6.0, n_freqs=10, f_max_hz=8.0), "validation"),
        )
    return (
        Stage("pcu-steps", PcuStepsPlan(), "fit"),
        Stage("multisine", MultisinePlan(), "fit"),
        Stage("static-ladder", StaticLadderPlan(), "fit"),
        Stage("validation multisine", MultisinePlan(duration_s=15.0, n_freqs=12, f_max_hz=8.0), "validation"),
    )


def rig_time_s(quick: bool = False) -> float:
    """The sequence's rig time, s (its plans' durations)."""
    return sum(stage.plan.duration_s for stage in sequence(quick))
