"""`softarm identify`'s work: the paper's model fitted from identification runs, and judged.

The PCU (eq. 4) from every run's commanded and measured Δp; the actuator and joint (eq. 3, 5)
from the dynamic runs (multisine, pcu-steps, open-loop-step); the static map from a
static-ladder run. The identified model is then simulated on each run's recorded Δp command
(PCU, then joint) and compared with what was measured: the fit % on the fitting runs and on
held-out validation runs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from app.ident.fit import Estimate, whiteness
from app.ident.joint import fit_joint
from app.ident.pcu import fit_pcu
from app.ident.response import IdentifiedModel, curve, fit_table
from app.ident.signals import RunSignals
from app.ident.static import StaticMap, static_map
from drivers.params import JointParams

DYNAMIC_KINDS = ("multisine", "pcu-steps", "open-loop-step")
"""Runs the joint's dynamics are fitted from (a static ladder is mostly at rest)."""
MIN_DYNAMIC_S = 10.0
"""A joint fit from less than this much motion is flagged."""
POOR_FIT_PCT = 80.0

Progress = Callable[[str], None]


@dataclass
class Identification:
    """The identified parameters, how well the model reproduces the runs, and what to watch."""

    params: dict[str, Estimate]
    fit_pct: dict[str, float | None]
    validation_fit_pct: dict[str, float | None] | None
    runs: list[str]
    validation_runs: list[str]
    whiteness: dict[str, dict[str, object]]
    static: StaticMap | None
    joint_source: str
    r_m: float
    added_inertia_kgm2: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    curves: list[dict[str, Any]] = field(default_factory=list, repr=False)

    def derived(self) -> dict[str, float]:
        """The numbers of eq. 6–8 the identified model gives (T_J, ζ, K_J), via JointParams."""
        p = self.joint_params(JointParams())
        return {"A_r2_nm_per_rad": p.stiffness_nm_per_rad, "B_r_nm_per_kgcm2": p.torque_gain_nm_per_kgcm2,
                "T_J_s": p.T_J_s, "zeta": p.zeta, "K_J_rad_per_kgcm2": p.K_J}  # fmt: skip

    def joint_params(self, base: JointParams) -> JointParams:
        """base with the identified eq. 3–5 parameters in force (the controller-side model)."""
        keys = ("A", "B", "C", "D", "J", "T_C", "K_C")
        return base.model_copy(update={k: self.params[k].value for k in keys if k in self.params} | {"r": self.r_m})

    def as_dict(self) -> dict[str, Any]:
        return {
            "params": {k: v.as_dict() for k, v in self.params.items()},
            "derived": self.derived(),
            "fit_pct": self.fit_pct,
            "validation_fit_pct": self.validation_fit_pct,
            "runs": self.runs,
            "validation_runs": self.validation_runs,
            "whiteness": self.whiteness,
            "static_map": self.static.as_dict() if self.static else None,
            "joint_source": self.joint_source,
            "added_inertia_kgm2": self.added_inertia_kgm2,
            "warnings": self.warnings,
        }


def _ladder(run: RunSignals) -> StaticMap:
    from app.experiments.plans import StaticLadderPlan

    plan = StaticLadderPlan.model_validate({k: v for k, v in run.plan.items()})
    return static_map(run, plan.lead_s, plan.hold_s, plan.schedule())


def identify(
    runs: list[RunSignals],
    validation: list[RunSignals] | None = None,
    *,
    model: JointParams | None = None,
    J_kgm2: float | None = None,
    progress: Progress | None = None,
) -> Identification:
    """Fit the model from `runs`, judge it on them and on `validation` (held out).

    model: the geometry (r) and, where the rig has no force sensors, the J the fit takes
    (J_kgm2 overrides it). Raises ValueError naming what the runs cannot give.
    """
    say = progress or (lambda _msg: None)
    base = model or JointParams()
    validation = validation or []
    warnings: list[str] = []
    dynamic = [r for r in runs if r.plan_kind in DYNAMIC_KINDS]
    ladders = [r for r in runs if r.plan_kind == "static-ladder"]
    if not dynamic:
        raise ValueError("RUN_ID: identify needs at least one dynamic run (multisine, pcu-steps or open-loop-step)")
    say("pressure control unit (eq. 4)")
    pcu = fit_pcu(runs)
    say("actuator and joint (eq. 3, 5)")
    sensors = all(r.has_force_sensors for r in dynamic)
    joint = fit_joint(dynamic, None if sensors else (J_kgm2 if J_kgm2 is not None else base.J))
    r_m = base.r
    params: dict[str, Estimate] = {
        "A": joint.k.scaled(1.0 / r_m**2),
        "B": joint.g.scaled(1.0 / r_m),
        "C": joint.C,
        "D": joint.D,
        "J": joint.J,
        "T_C": pcu.T_C,
        "K_C": pcu.K_C,
        "dead_time_s": pcu.dead_time_s,
        "hysteresis": joint.hysteresis,
        "hysteresis_stiffness": joint.hysteresis_stiffness,
    }
    static = None
    if ladders:
        say("static characteristic")
        static = _ladder(ladders[0])
    say("simulating the identified model on the recorded inputs")
    model_now = IdentifiedModel.of_fits(pcu, joint)
    curves = [curve(r, model_now, "fit") for r in runs]
    held = [curve(r, model_now, "validation") for r in validation]
    fits = fit_table(curves)
    val = fit_table(held) if held else None
    curves += held
    white = {
        "torque_nm": whiteness(joint.residual_nm, dynamic[0].dt_s),
        "dp_kgcm2": whiteness(pcu.residual_kgcm2, runs[0].dt_s),
    }
    warnings += [f"{name}: left on its bound by the fit (the data do not determine it)"
                 for name in (*pcu.at_bound, *joint.at_bound)]  # fmt: skip
    moving_s = sum(r.duration_s for r in dynamic)
    if moving_s < MIN_DYNAMIC_S:
        warnings.append(f"runs: {moving_s:.1f} s of dynamic runs; a multisine of {MIN_DYNAMIC_S:g} s or more "
                        "fits A, B, C, D better")  # fmt: skip
    if not any(r.plan_kind == "multisine" for r in dynamic):
        warnings.append("runs: no multisine run; the joint is fitted from steps alone (poor excitation of C and D)")
    if not validation:
        warnings.append("validation: no held-out run; pass --validation RUN_ID to judge the model on new data")
    for role, table in (("fit", fits), ("validation", val or {})):
        for channel, pct in table.items():
            if pct is not None and pct < POOR_FIT_PCT:
                warnings.append(f"{role}_fit_pct.{channel}: {pct:.1f} %, below {POOR_FIT_PCT:g} %")
    for stderr_name, est in params.items():
        if (
            est.stderr is not None
            and est.value != 0
            and est.stderr > 0.2 * abs(est.value)
            and stderr_name in ("A", "B", "D", "J", "T_C", "K_C")
        ):
            warnings.append(f"{stderr_name}: uncertain (standard error {100 * est.stderr / abs(est.value):.0f} %)")
    added = {r.run_id: r.added_inertia_kgm2 for r in (*runs, *validation) if r.added_inertia_kgm2}
    return Identification(params, fits, val, [r.run_id for r in runs], [r.run_id for r in validation], white,
                          static, joint.source, r_m, added, warnings, curves)  # fmt: skip
