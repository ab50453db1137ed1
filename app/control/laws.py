"""Each control law once: its name, its gains (a pydantic model per law), what its tick uses,
which analysis judges it and what `softarm tune` searches.

The facts about a law used to be spread over six tables (the gains models, the wire names, the
model-free laws, the laws with a torque loop, the laws the sampled analysis takes, the tune's
search ranges); each is now a field of the law's `LawSpec` in `LAWS`, and the loop, the gate,
the analysis, the tune and the API read them there. A preset (app.control.gains) is a law plus
gains. Every gain is finite and in range, so a bad value is refused at the edge with its name.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from app.control.layout import GAIN_INDEX, N_GAINS, G, Law
from app.paper import PAPER
from drivers.params import Count, Real

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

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
    for key, info in LAWS[law].gains.model_fields.items():
        x = float(v[GAIN_INDEX[key]])
        if key == "feedback":
            out[key] = "sensors" if x else "model"
        else:
            out[key] = int(x) if info.annotation is int else x
    return out


class GainsModel(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    def to_vector(self) -> npt.NDArray[np.float64]:
        """The compiled laws' gains vector (layout G), defaults where this law has none."""
        import numpy as np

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


class PidGains(GainsModel):
    """Eq. 9: Δp = K_P e + K_I ∫e + K_D d/dt, derivative on the measurement, filtered."""

    Kp: Real = _gain(PAPER.zn_Kp_used.value, P_MAX, "Proportional gain, (kg/cm²)/rad.")
    Ki: Real = _gain(PAPER.zn_Ki_used.value, I_MAX, "Integral gain, (kg/cm²)/(rad·s).")
    Kd: Real = _gain(PAPER.zn_Kd_used.value, D_MAX, "Derivative gain, (kg/cm²)·s/rad.")
    Tf: Real = Field(0.005, ge=1e-4, le=1.0, allow_inf_nan=False, description="Derivative filter time constant, s.")


class PGains(GainsModel):
    """Proportional position control, Δp = K_P e (the Ziegler–Nichols experiment)."""

    Kp: Real = _gain(1.0, P_MAX, "Proportional gain, (kg/cm²)/rad.")


class _InnerGains(GainsModel):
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


class OffGains(GainsModel):
    """The safe state has no gains."""


Analysis = Literal["pid", "p-only", "torque", "cascade", "adaptive-cascade"]
"""Which linear analysis judges a law's gains (app.analysis.summary), and the sampled one with it."""

# The tune's log-scale search ranges: positive (log10 needs it) and inside the gains models' limits.
_CASCADE_SEARCH: dict[str, tuple[float, float]] = {
    "Kp_pos": (0.5, 50.0),  # N·m/rad; paper 4, retuned 12
    "Ki_pos": (0.1, 100.0),  # N·m/(rad·s); paper 8, retuned 2
    "Kd_pos": (0.01, 5.0),  # N·m·s/rad; paper 0 (clipped to the floor), retuned 0.9
    "Kp_tau": (0.01, 20.0),  # (kg/cm²)/(N·m); paper 0.1, retuned 3
    "Ki_tau": (0.5, 200.0),  # (kg/cm²)/(N·m·s); paper 10, retuned 15
}
# (kg/cm²)/rad, /(rad·s), ·s/rad; ZN 0.4/7/0.08, CHR 0.2/4/0.0014; K_crit ≈ 1.25 caps Kp.
_PID_SEARCH: dict[str, tuple[float, float]] = {"Kp": (0.02, 5.0), "Ki": (0.1, 100.0), "Kd": (1e-4, 1.0)}


@dataclass(frozen=True)
class LawSpec:
    """A control law: what the interfaces call it, its gains, and what the rest of softarm asks of it."""

    law: Law
    name: str
    """Its name on the wire (the segment's header, the API, the analysis)."""
    gains: type[GainsModel]
    uses_model: bool
    """Its tick reads the controller-side model (eq. 3–5): a new model goes in force only after the
    gate has judged it, and never under it while it runs."""
    torque_loop: bool = False
    """It has the inner torque PI (eq. 10): a torque plan runs that loop alone."""
    analysis: Analysis | None = None
    """The linear analysis that judges its gains (None: it runs no gains to judge)."""
    search: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    """`softarm tune`'s log-scale range per gain (empty: tune does not search this law)."""

    @property
    def cascade(self) -> bool:
        """Outer position PI (eq. 11) around the inner torque loop, every `ratio` ticks."""
        return self.analysis in ("cascade", "adaptive-cascade")

    def runs_gains(self) -> bool:
        """Whether it runs gains (off and the relay do not): such a law gets a verdict."""
        return bool(self.gains.model_fields)


def _cascade(law: Law, name: str, gains: type[GainsModel], analysis: Analysis = "cascade") -> LawSpec:
    """A cascade (eq. 10, 11): on the model, with a torque loop, its five PI gains searched."""
    return LawSpec(law, name, gains, uses_model=True, torque_loop=True, analysis=analysis, search=_CASCADE_SEARCH)


LAWS: dict[Law, LawSpec] = {
    s.law: s
    for s in (
        LawSpec(Law.OFF, "off", OffGains, uses_model=False),
        LawSpec(Law.PID, "pid", PidGains, uses_model=False, analysis="pid", search=_PID_SEARCH),
        _cascade(Law.PI_PI, "pi-pi", CascadeGains),
        _cascade(Law.PI_MBPI, "pi-mbpi", CascadeGains),
        LawSpec(Law.TORQUE, "torque", TorqueGains, uses_model=True, torque_loop=True, analysis="torque"),
        LawSpec(Law.P_ONLY, "p-only", PGains, uses_model=False, analysis="p-only"),
        # The relay's amplitude and hysteresis are its plan's; it holds the model's static Δp.
        LawSpec(Law.RELAY, "relay", OffGains, uses_model=True),
        # The cascade's gains are searched; the estimator keeps its settings.
        _cascade(Law.PI_MBPI_ADAPTIVE, "pi-mbpi-adaptive", AdaptiveGains, "adaptive-cascade"),
    )
}
"""Every law's description, in the order of `Law`."""
if tuple(LAWS) != tuple(Law):
    raise ImportError(f"LAWS describes {[law.name for law in LAWS]}, Law has {[law.name for law in Law]}")


def sensors_read(law: Law, g: npt.NDArray[np.float64]) -> tuple[str, ...]:
    """The sensors `law` reads with the gains vector `g` (app.control.compiled): the encoder (every
    law that closes a loop), the pressures (the model's torque, eq. 3, from the measured Δp: the
    PI-MBPI, the adaptive law, the torque loop on the model) and the force sensors (PI-PI's torque;
    the torque loop with feedback=sensors; the adaptive law with adapt_sensors=1). The names are
    a rig joint's `sensors` fields (app.rigs.model.Sensors)."""
    if law == Law.OFF:
        return ()
    read = ["encoder"]
    if law in (Law.PI_MBPI, Law.PI_MBPI_ADAPTIVE) or (law == Law.TORQUE and g[G.TAU_SENSORS] == 0.0):
        read.append("pressure")
    if (
        law == Law.PI_PI
        or (law == Law.TORQUE and g[G.TAU_SENSORS] != 0.0)
        or (law == Law.PI_MBPI_ADAPTIVE and g[G.ADAPT_SENSORS] != 0.0)
    ):
        read.append("force")
    return tuple(read)


LAW_NAMES: dict[Law, str] = {law: s.name for law, s in LAWS.items()}
"""Law → its name on the wire (a view of LAWS)."""
