"""Simulator parameters: the paper's joint plus what only a simulation has.

The two muscles follow the Bridgestone law (eq. 1); its D0, a and b are fitted so that the
small-signal stiffness and pressure gain at rest equal eq. 3's A r² and B r.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from pydantic import Field

from drivers.params import KGCM2_TO_PA, Count, JointParams, Real


@enum.unique
class P(enum.IntEnum):
    """Layout of the float64 parameter vector the compiled plant reads (see PlantParams.to_array)."""

    R = 0
    LMAX = 1
    EPS0 = 2
    AD2 = 3  # a·D0², m²
    BD2 = 4  # b·D0², m²
    C = 5
    D = 6
    J = 7
    TC = 8
    KC = 9
    P0 = 10
    DPMAX = 11
    PMIN = 12
    PMAX = 13
    PHIMAX = 14
    HYST_FC = 15
    HYST_SIGMA = 16
    NOISE_P = 17
    NOISE_F = 18
    ENC_RES = 19
    SUBSTEPS = 20
    CLAMPED = 21
    CLAMP_ANGLE = 22
    AD2_END = 23  # a·D0² at the end of the drift, m² (= AD2 without one)
    BD2_END = 24  # b·D0² at the end of the drift, m²
    DRIFT_S = 25  # the drift's duration, s, from the plant's time 0 (0: none)


N_PLANT_PARAMS = len(P)


@dataclass(frozen=True)
class BridgestoneFit:
    """Muscle parameters of eq. 1 that reproduce eq. 3's A and B at rest.

    Only a·D0² and b·D0² are fixed by A and B; D0 follows from closing the McKibben
    relations a = 3π/(4 tan²θ0), b = π/(4 sin²θ0) (Chou & Hannaford), so b/a = 1/(3 cos²θ0).
    """

    D0_m: float
    a: float
    b: float
    braid_angle_deg: float

    @property
    def zero_force_contraction(self) -> float:
        """Contraction ratio at which eq. 1 gives zero force: (1 − ε)² = b/a."""
        return 1.0 - math.sqrt(self.b / self.a)


def fit_bridgestone(p: JointParams) -> BridgestoneFit:
    """Solve eq. 1's D0, a, b from eq. 3's A and B at co-contraction p0 and rest angle.

    With l₁ = l₀ + rφ and l₂ = l₀ − rφ, p₁ = p0 − Δp and p₂ = p0 + Δp, τ = (F₂ − F₁) r
    expands exactly to eq. 2; at φ = Δp = 0 its slopes are
    ∂τ/∂φ = −4 a D0² p0 (1 − ε₀) r² / l_max = A r² and
    ∂τ/∂Δp = 2 D0² [a (1 − ε₀)² − b] r = B r.
    """
    eps0 = p.pretension
    p0_pa = p.p0 * KGCM2_TO_PA
    ad2 = -p.A * p.l_max / (4.0 * p0_pa * (1.0 - eps0))
    bd2 = ad2 * (1.0 - eps0) ** 2 - (p.B / KGCM2_TO_PA) / 2.0
    if bd2 <= 0.0:
        raise ValueError("B: too large for A at this pre-tension (the fitted muscle would need b <= 0)")
    cos2 = ad2 / (3.0 * bd2)
    if not 0.0 < cos2 < 1.0:
        raise ValueError("A, B: no real braid angle reproduces this A/B ratio (need b/a > 1/3)")
    theta0 = math.acos(math.sqrt(cos2))
    a = 3.0 * math.pi / (4.0 * math.tan(theta0) ** 2)
    d0 = math.sqrt(ad2 / a)
    return BridgestoneFit(D0_m=d0, a=a, b=bd2 / d0**2, braid_angle_deg=math.degrees(theta0))


class PlantParams(JointParams):
    """Everything the simulator needs: the joint (eq. 1–5) plus friction, sensors and load."""

    hysteresis: Real = Field(
        0.15, ge=0, le=10.0, description="Cord/tube friction (Dahl model) Coulomb level, N·m; 0 turns hysteresis off."
    )
    hysteresis_stiffness: Real = Field(
        100.0, ge=1e-3, le=1e6, description="Dahl pre-sliding stiffness, N·m/rad (how sharp the corners are)."
    )
    p_min: Real = Field(0.0, ge=0, le=10.0, description="Per-muscle pressure floor, kg/cm².")
    p_max: Real = Field(6.0, ge=0.1, le=20.0, description="Per-muscle pressure ceiling, kg/cm².")
    pressure_noise: Real = Field(0.005, ge=0, le=1.0, description="Pressure sensor noise (1σ), kg/cm².")
    force_noise: Real = Field(0.2, ge=0, le=100.0, description="Force sensor noise (1σ), N.")
    encoder_steps: Count = Field(8000, ge=16, le=2**24, description="Encoder steps per turn.")
    load_arm_m: Real = Field(
        math.sqrt((0.036 - 0.0085) / 0.8),
        ge=1e-3,
        le=2.0,
        description="Distance of an attached load from the axis, m (0.8 kg here turns J 0.0085 into 0.036).",
    )
    substeps: Count = Field(5, ge=5, le=1000, description="Integration steps per 2 kHz tick (5 → 10 kHz).")
    drift_A_pct: Real = Field(0.0, ge=-50.0, le=50.0, description="A's change over the drift, % (a slow drift "
                              "of the muscles: temperature, wear).")  # fmt: skip
    drift_B_pct: Real = Field(0.0, ge=-50.0, le=50.0, description="B's change over the drift, % (a warming "
                              "muscle: B −20 % over 60 s).")  # fmt: skip
    drift_s: Real = Field(60.0, gt=0.0, le=86_400.0, description="The drift's duration from the simulator's "
                          "start, s (linear; A and B hold their end values after it).")  # fmt: skip

    def drifted(self) -> PlantParams:
        """This joint at the end of its drift (A and B changed by drift_A_pct, drift_B_pct)."""
        return self.model_copy(update={"A": self.A * (1.0 + self.drift_A_pct / 100.0),
                                       "B": self.B * (1.0 + self.drift_B_pct / 100.0),
                                       "drift_A_pct": 0.0, "drift_B_pct": 0.0})  # fmt: skip

    def inertia_with_load(self, load_kg: float) -> float:
        """J with a point mass attached at load_arm_m, kg·m²."""
        return self.J + load_kg * self.load_arm_m**2

    def to_array(self) -> npt.NDArray[np.float64]:
        """The float64 vector the compiled plant reads (layout P)."""
        fit = fit_bridgestone(self)
        v = np.zeros(N_PLANT_PARAMS)
        v[P.R] = self.r
        v[P.LMAX] = self.l_max
        v[P.EPS0] = self.pretension
        v[P.AD2] = fit.a * fit.D0_m**2
        v[P.BD2] = fit.b * fit.D0_m**2
        v[P.C] = self.C
        v[P.D] = self.D
        v[P.J] = self.J
        v[P.TC] = self.T_C
        v[P.KC] = self.K_C
        v[P.P0] = self.p0
        v[P.DPMAX] = self.dp_max
        v[P.PMIN] = self.p_min
        v[P.PMAX] = self.p_max
        v[P.PHIMAX] = self.angle_limit_rad
        v[P.HYST_FC] = self.hysteresis
        v[P.HYST_SIGMA] = self.hysteresis_stiffness
        v[P.NOISE_P] = self.pressure_noise
        v[P.NOISE_F] = self.force_noise
        v[P.ENC_RES] = 2.0 * math.pi / self.encoder_steps
        v[P.SUBSTEPS] = self.substeps
        v[P.CLAMPED] = 0.0
        v[P.CLAMP_ANGLE] = 0.0
        # A drift moves a·D0² and b·D0² linearly: eq. 3's A ∝ a·D0² and B ∝ a·D0²(1 − ε₀)² − b·D0²
        # are linear in them, so A and B move linearly too, from their values to the drifted ones.
        drifting = self.drift_A_pct != 0.0 or self.drift_B_pct != 0.0
        try:
            end = fit_bridgestone(self.drifted()) if drifting else fit
        except ValueError as exc:
            raise ValueError(f"drift_A_pct, drift_B_pct: the muscle at the drift's end is impossible ({exc})") from None
        v[P.AD2_END] = end.a * end.D0_m**2
        v[P.BD2_END] = end.b * end.D0_m**2
        v[P.DRIFT_S] = self.drift_s if drifting else 0.0
        return v
