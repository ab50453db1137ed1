"""Gains as validated data, the controller presets, and their compiled-vector form.

Schemas in families (FastAPI template): one model per law; a preset is a law plus gains.
Every field is finite and in range, so a bad value is refused at the edge with its name.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from app.control.layout import GAIN_INDEX, N_GAINS, N_MODEL, G, Law, M
from app.errors import field_name, validation_message
from app.names import PRESET_NAMES, check_names
from app.paper import PAPER
from drivers.params import Count, JointParams, Real

# Upper bounds of the gains: far beyond any useful tuning (the stability analysis judges
# those), yet finite, so no value reaches the analysis or the loop that the numbers can't
# carry. With Δp limited to ±2 kg/cm² and the encoder's 0.8 mrad steps, Kp 1000 already
# turns one encoder step into 0.8 kg/cm²: a bang-bang controller. A key shared by two laws
# (Kp of the PID and of P-only) has one bound: the loop checks them per key (gain_bounds).
P_MAX = 1000.0
"""Proportional gains: (kg/cm²)/rad (PID, P-only) or N·m/rad (the cascade's outer loop)."""
I_MAX = 10_000.0
"""Integral gains, per second."""
D_MAX = 100.0
"""Derivative / velocity feedback gains, times a second."""
TAU_LIMIT_MAX_NM = 50.0
"""The torque reference's highest limit, N·m (a torque set-point lies within it)."""
P_TAU_MAX = 100.0
"""Inner torque loop's proportional gain, (kg/cm²)/(N·m): B r ≈ 3.3 N·m per kg/cm² makes this a loop gain of 330."""


def _gain(default: float, high: float, description: str) -> Any:
    return Field(default, ge=0.0, le=high, allow_inf_nan=False, description=description)


def encode_gain(key: str, value: float | str) -> float:
    """A gain as the compiled laws store it (the torque feedback source is 1.0 for the sensors)."""
    return float(value == "sensors") if key == "feedback" else float(value)


def gains_from_vector(law: Law, v: npt.NDArray[np.float64]) -> dict[str, float | int | str]:
    """The inverse of to_vector: a law's gains by name from a gains vector."""
    out: dict[str, float | int | str] = {}
    for key, field in GAINS_MODEL[law].model_fields.items():
        x = float(v[GAIN_INDEX[key]])
        if key == "feedback":
            out[key] = "sensors" if x else "model"
        else:
            out[key] = int(x) if field.annotation is int else x
    return out


class _Gains(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    def to_vector(self) -> npt.NDArray[np.float64]:
        """The compiled laws' gains vector (layout G), defaults where this law has none."""
        v = np.zeros(N_GAINS)
        v[G.TF] = 0.005
        v[G.TV] = 0.003
        v[G.RATIO] = 10
        v[G.TAU_LIMIT] = 10.0
        v[G.FORGET_S] = ADAPT_DEFAULTS["forget_s"]
        v[G.ADAPT_HZ] = ADAPT_DEFAULTS["adapt_hz"]
        v[G.ADAPT_SPREAD] = ADAPT_DEFAULTS["adapt_spread"]
        for key, value in self.model_dump().items():
            v[GAIN_INDEX[key]] = encode_gain(key, value)
        return v


class PidGains(_Gains):
    """Eq. 9: Δp = K_P e + K_I ∫e + K_D d/dt, derivative on the measurement, filtered."""

    Kp: Real = _gain(PAPER.zn_Kp_used.value, P_MAX, "Proportional gain, (kg/cm²)/rad.")
    Ki: Real = _gain(PAPER.zn_Ki_used.value, I_MAX, "Integral gain, (kg/cm²)/(rad·s).")
    Kd: Real = _gain(PAPER.zn_Kd_used.value, D_MAX, "Derivative gain, (kg/cm²)·s/rad.")
    Tf: Real = Field(0.005, ge=1e-4, le=1.0, allow_inf_nan=False, description="Derivative filter time constant, s.")


class PGains(_Gains):
    """Proportional position control, Δp = K_P e (the Ziegler–Nichols experiment)."""

    Kp: Real = _gain(1.0, P_MAX, "Proportional gain, (kg/cm²)/rad.")


class _InnerGains(_Gains):
    """The inner torque PI (eq. 10), shared by torque mode and the cascades."""

    Kp_tau: Real = _gain(PAPER.Kp_tau.value, P_TAU_MAX, "Inner proportional gain, (kg/cm²)/(N·m).")
    Ki_tau: Real = _gain(PAPER.Ki_tau.value, I_MAX, "Inner integral gain, (kg/cm²)/(N·m·s).")
    tau_limit: Real = Field(10.0, gt=0.0, le=TAU_LIMIT_MAX_NM, allow_inf_nan=False,
                            description="Torque reference limit, N·m.")  # fmt: skip
    Tv: Real = Field(0.003, ge=1e-4, le=1.0, allow_inf_nan=False, description="Velocity observer time constant, s.")


class TorqueGains(_InnerGains):
    """Torque mode: the inner loop alone, on the model's torque or the force sensors'."""

    feedback: Literal["model", "sensors"] = Field("model", description="Torque fed back: eq. 3's or measured.")


class CascadeGains(_InnerGains):
    """PI position (eq. 11) around the PI torque loop, with the model feedforward."""

    Kp_pos: Real = _gain(PAPER.Kp_pos.value, P_MAX, "Outer proportional gain, N·m/rad.")
    Ki_pos: Real = _gain(PAPER.Ki_pos.value, I_MAX, "Outer integral gain, N·m/(rad·s).")
    Kd_pos: Real = _gain(0.0, D_MAX, "Outer velocity feedback, N·m·s/rad (0 in the paper).")
    ff: Real = Field(0.0, ge=0.0, le=1.0, allow_inf_nan=False, description="Model feedforward weight (0 off, 1 full).")
    ratio: Count = Field(10, ge=1, le=100, description="Inner ticks per outer tick (10: 2 kHz inner, 200 Hz outer).")


ADAPT_DEFAULTS: dict[str, float] = {"forget_s": 2.0, "adapt_hz": 15.0, "adapt_spread": 0.5}
"""The estimator's defaults: a 2 s memory (a drift over a minute is followed, noise is averaged
over 4000 ticks), regressors filtered at 15 Hz, and A r² within ±50 % of the model's (the ±20 %
spread of A and B makes the ratio 0.67–1.5)."""


class AdaptiveGains(CascadeGains):
    """The PI-MBPI on an estimated model: the cascade's gains and the estimator's settings."""

    forget_s: Real = Field(ADAPT_DEFAULTS["forget_s"], ge=0.05, le=600.0, allow_inf_nan=False,
                           description="Estimator memory (forgetting time constant), s.")  # fmt: skip
    adapt_hz: Real = Field(ADAPT_DEFAULTS["adapt_hz"], ge=0.5, le=50.0, allow_inf_nan=False,
                           description="Bandwidth of the estimator's regressor filter, Hz.")  # fmt: skip
    adapt_sensors: Count = Field(0, ge=0, le=1, description="1: the estimator regresses on the force sensors' "
                                 "torque (a rig with them), 0: on the encoder's J₀ φ̈ (the paper's rig).")  # fmt: skip
    adapt_spread: Real = Field(ADAPT_DEFAULTS["adapt_spread"], ge=0.0, le=0.8, allow_inf_nan=False,
                               description="The estimate's admissible range: A r² within ± this fraction "
                                           "of the model's.")  # fmt: skip


class OffGains(_Gains):
    """The safe state has no gains."""


GAINS_MODEL: dict[Law, type[_Gains]] = {
    Law.OFF: OffGains,
    Law.PID: PidGains,
    Law.PI_PI: CascadeGains,
    Law.PI_MBPI: CascadeGains,
    Law.TORQUE: TorqueGains,
    Law.P_ONLY: PGains,
    Law.RELAY: OffGains,  # the relay's amplitude and hysteresis are its plan's
    Law.PI_MBPI_ADAPTIVE: AdaptiveGains,
}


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

    def validated_gains(self) -> _Gains:
        return GAINS_MODEL[self.law].model_validate(self.gains)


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
        ),
        ControllerSpec(
            name="pi-mbpi",
            law=Law.PI_MBPI,
            gains=RETUNED_CASCADE,
            description="Model-based cascade, retuned, with the model feedforward.",
        ),
        ControllerSpec(
            name="pi-mbpi-adaptive",
            law=Law.PI_MBPI_ADAPTIVE,
            gains={**ADAPTIVE_CASCADE, **ADAPT_DEFAULTS},
            description="Model-based cascade on an actuator model estimated online (RLS), retuned.",
        ),
        ControllerSpec(
            name="pi-pi",
            law=Law.PI_PI,
            gains=RETUNED_CASCADE,
            description="Cascade on the force sensors, retuned, with the model feedforward.",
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


def resolve(name: str, overrides: dict[str, Any] | None = None) -> tuple[ControllerSpec, _Gains]:
    """The preset `name` with gain overrides applied and validated.

    Raises ValueError naming the field and what is allowed.
    """
    if name not in PRESETS:
        raise ValueError(f"controller: unknown {name!r}; allowed: {', '.join(PRESETS)}")
    spec = PRESETS[name]
    model = GAINS_MODEL[spec.law]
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
    p: JointParams, angle_margin_rad: float = 0.05, off_rate_kgcm2_s: float = 4.0
) -> npt.NDArray[np.float64]:
    """The controller-side model vector (layout M) from the joint's parameters."""
    v = np.zeros(N_MODEL)
    v[M.A] = p.A
    v[M.B] = p.B
    v[M.C] = p.C
    v[M.D] = p.D
    v[M.R] = p.r
    v[M.J] = p.J
    v[M.TC] = p.T_C
    v[M.DPMAX] = p.dp_max
    v[M.PHIMAX] = p.angle_limit_rad - angle_margin_rad
    v[M.OFF_RATE] = off_rate_kgcm2_s
    return v
