"""The controller presets (a law of app.control.laws plus its gains), and the model's vector.

A preset also says where the interfaces offer it, which presets `softarm tune` compares a tuned
result of it with, and whether the gate judges it before a new model goes in force.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, ValidationError

from app.control.laws import ADAPT_DEFAULTS, LAWS, GainsModel
from app.control.layout import N_MODEL, Law, M
from app.errors import field_name, validation_message
from app.names import PRESET_NAMES, TUNED_PRESETS, check_names
from app.paper import PAPER
from drivers.params import JointParams

Offer = Literal["switch", "experiment", "sweep"]
"""Where an interface offers a preset: the operator's mode switch, the experiment launcher, a sweep."""
EVERYWHERE: tuple[Offer, ...] = ("switch", "experiment", "sweep")


class ControllerSpec(BaseModel):
    """A named controller: its law and gains, and where the interfaces offer it (a preset that
    only a plan runs, the critical-gain search's P-only, is offered nowhere)."""

    model_config = ConfigDict(frozen=True)

    name: str
    law: Law
    gains: dict[str, float]
    description: str = ""
    offered: tuple[Offer, ...] = EVERYWHERE
    tuned_against: tuple[str, ...] = ()
    """The presets `softarm tune` compares a tuned result of this one with (none: not tuned)."""
    judged_on_new_model: bool = False
    """Judged by the gate, besides the active controller, before a calibration's model goes in
    force (the model-based cascades an operator switches to after a calibration)."""

    @property
    def gains_model(self) -> type[GainsModel]:
        """The pydantic model of this preset's gains (its law's)."""
        return LAWS[self.law].gains

    def validated_gains(self) -> GainsModel:
        return self.gains_model.model_validate(self.gains)


# The cascade retuned for this plant (see the report's "Why the defaults differ from the paper"):
# a faster, stiffer inner loop, velocity feedback in the outer loop for damping (the least
# damped pole of Table 1's loop goes from ζ 0.03 to ≥ 0.29 over J 0.0085–0.036 and T_C
# 0.08–0.17 s), and the model feedforward of the reference (eq. 3–5 inverted, PCU lead).
RETUNED_CASCADE: dict[str, float] = {
    "Kp_pos": 12.0,
    "Ki_pos": 2.0,
    "Kd_pos": 0.9,
    "Kp_tau": 3.0,
    "Ki_tau": 15.0,
    "ff": 1.0,
}

# The adaptive PI-MBPI's cascade: the retuned one with a stiffer outer P and inner P. On a model
# right in A r² / B r the cascade can push harder without the overshoot a wrong ratio causes:
# found by a screen of 144 stable candidates over the scenarios `softarm bench adaptive` judges
# (every target met, worst overshoot 8.8 %, least damping 0.33), the lowest Δp noise at rest of
# those (0.053 kg/cm² rms; a tuned Kp_tau of 11 met them too but chattered at 0.29).
ADAPTIVE_CASCADE: dict[str, float] = {**RETUNED_CASCADE, "Kp_pos": 14.0, "Kp_tau": 4.5}

# The paper's gains (section 4) and this project's retuned defaults.
PRESETS: dict[str, ControllerSpec] = {
    s.name: s
    for s in (
        ControllerSpec(
            name="off", law=Law.OFF, gains={}, description="Safe state: Δp ramped to 0.", offered=("switch",)
        ),
        ControllerSpec(
            name="pid-zn",
            law=Law.PID,
            gains=PAPER.zn_gains_used,
            description="PID tuned by Ziegler–Nichols, detuned as in the paper.",
        ),
        ControllerSpec(
            name="pid-chr",
            law=Law.PID,
            gains=PAPER.chr_gains_used,
            description="PID tuned by Chien–Hrones–Reswick, detuned as in the paper.",
        ),
        ControllerSpec(
            name="pid",
            law=Law.PID,
            gains=PAPER.zn_gains_used,
            description="PID with custom gains (starts from pid-zn).",
            tuned_against=("pid-zn", "pid-chr"),
        ),
        ControllerSpec(
            name="pi-mbpi",
            law=Law.PI_MBPI,
            gains=RETUNED_CASCADE,
            description="Model-based cascade, retuned, with the model feedforward.",
            tuned_against=("pi-mbpi", "pi-mbpi-paper"),
            judged_on_new_model=True,
        ),
        ControllerSpec(
            name="pi-mbpi-adaptive",
            law=Law.PI_MBPI_ADAPTIVE,
            gains={**ADAPTIVE_CASCADE, **ADAPT_DEFAULTS},
            description="Model-based cascade on an actuator model estimated online (RLS), retuned.",
            tuned_against=("pi-mbpi-adaptive", "pi-mbpi"),
            judged_on_new_model=True,
        ),
        ControllerSpec(
            name="pi-pi",
            law=Law.PI_PI,
            gains=RETUNED_CASCADE,
            description="Cascade on the force sensors, retuned, with the model feedforward.",
            tuned_against=("pi-pi", "pi-pi-paper"),
        ),
        ControllerSpec(
            name="pi-mbpi-paper",
            law=Law.PI_MBPI,
            gains=PAPER.cascade_gains,
            description="Model-based cascade with the paper's gains.",
            offered=("experiment", "sweep"),
        ),
        ControllerSpec(
            name="pi-pi-paper",
            law=Law.PI_PI,
            gains=PAPER.cascade_gains,
            description="Cascade on the force sensors with the paper's gains.",
            offered=("experiment",),
        ),
        ControllerSpec(
            name="torque",
            law=Law.TORQUE,
            gains={"Kp_tau": RETUNED_CASCADE["Kp_tau"], "Ki_tau": RETUNED_CASCADE["Ki_tau"]},
            description="Inner torque loop alone (passive movement).",
            offered=("switch", "experiment"),
        ),
        ControllerSpec(
            name="p-only", law=Law.P_ONLY, gains={"Kp": 1.0}, description="P-only (critical gain).", offered=()
        ),
    )
}
check_names(PRESETS, PRESET_NAMES, "presets")
check_names((n for n, s in PRESETS.items() if s.tuned_against), TUNED_PRESETS, "tuned presets", ordered=False)


def resolve(name: str, overrides: dict[str, Any] | None = None) -> tuple[ControllerSpec, GainsModel]:
    """The preset `name` with gain overrides applied and validated.

    Raises ValueError naming the field and what is allowed.
    """
    if name not in PRESETS:
        raise ValueError(f"controller: unknown {name!r}; allowed: {', '.join(PRESETS)}")
    spec = PRESETS[name]
    model = spec.gains_model
    merged = {**spec.gains, **(overrides or {})}
    unknown = sorted(set(merged) - set(model.model_fields))
    if unknown:
        allowed = ", ".join(model.model_fields) or "none"
        raise ValueError(f"{field_name(unknown[0])}: not a gain of {name}; allowed: {allowed}")
    try:
        gains = model.model_validate(merged)
    except ValidationError as exc:
        raise ValueError(validation_message(exc)) from None
    return spec, gains


def model_vector(
    p: JointParams, angle_margin_rad: float = 0.05, off_rate_kgcm2_s: float = 4.0, limit_rad: float | None = None
) -> npt.NDArray[np.float64]:
    """The controller-side model vector (layout M) from the joint's parameters; `limit_rad`: a
    limit tighter than the muscles' own (a rig's), which the set-point, the plans and the
    supervisor's trip then hold to (less the margin, as the muscles' limit)."""
    v = np.zeros(N_MODEL)
    v[M.A] = p.A
    v[M.B] = p.B
    v[M.C] = p.C
    v[M.D] = p.D
    v[M.R] = p.r
    v[M.J] = p.J
    v[M.TC] = p.T_C
    v[M.DPMAX] = p.dp_max
    limit = p.angle_limit_rad if limit_rad is None else min(p.angle_limit_rad, limit_rad)
    v[M.PHIMAX] = limit - angle_margin_rad
    v[M.OFF_RATE] = off_rate_kgcm2_s
    return v
