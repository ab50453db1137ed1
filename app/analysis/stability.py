"""Stability of the linearised PI-PI cascade (Table 1, eqs. 12–16) and of the PID loop (eq. 9).

The cascade is assembled from its blocks (each a line of the paper's equations), so its
characteristic polynomial is a result, not a transcription of eq. 15 (whose printed s¹ term is
wrong, NOTES item 3); the tests check the assembly's poles against python-control's interconnect
of the same blocks, and the Hurwitz determinants of eq. 16's coefficients against the poles.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict

from app.analysis.linear import joint_tf, pcu_tf
from drivers.params import JointParams

if TYPE_CHECKING:  # python-control (and the matplotlib it imports) loads on first use: 2.5 s off every server start
    import control as ct

_FROZEN = ConfigDict(frozen=True, extra="forbid")

ComplexPair = tuple[float, float]
"""A complex number as [re, im], so results serialise to plain JSON."""


class CascadeStability(BaseModel):
    """Hurwitz analysis of the linear cascade: eq. 16's a0..a5, minors H1..H5 and the poles."""

    model_config = _FROZEN

    char_poly: list[float]
    hurwitz_minors: list[float]
    poles: list[ComplexPair]
    damping_min: float
    stable: bool


class PidStability(BaseModel):
    """Closed-loop poles and the open-loop margins of the PID loop; a null margin is infinite."""

    model_config = _FROZEN

    poles: list[ComplexPair]
    damping_min: float
    stable: bool
    gain_margin: float | None
    gain_margin_db: float | None
    phase_margin_deg: float | None
    crossover_rad_s: float | None
    phase_crossover_rad_s: float | None


class UltimateGain(BaseModel):
    """P-only ultimate (critical) gain and period of the linear PCU × joint plant, as ZN needs."""

    model_config = _FROZEN

    K_crit: float
    T_crit_s: float
    omega_crit_rad_s: float


def sorted_pairs(values: npt.NDArray[np.complex128]) -> list[ComplexPair]:
    """Complex values as [re, im] pairs, most unstable first."""
    ordered = sorted((complex(v) for v in values), key=lambda z: (-z.real, z.imag))
    return [(z.real, z.imag) for z in ordered]


def _finite_or_none(value: float) -> float | None:
    """python-control reports a missing crossover as inf or nan; JSON wants null."""
    value = float(value)
    return value if math.isfinite(value) else None


CASCADE_STATES = ("z_pos", "z_tau", "dp", "phi", "phi_dot")
"""The closed cascade's states: the two PI integrators, the PCU's Δp (eq. 4), the joint's φ, φ̇."""


def cascade_matrices(
    p: JointParams, Kp_pos: float, Ki_pos: float, Kp_tau: float, Ki_tau: float, Kd_pos: float = 0.0
) -> tuple[npt.NDArray[np.float64], ...]:
    """(A, B, C, D) of the closed PI-PI cascade of Fig. 15 / Table 1, φ_ref to (φ, τ_a, Δp).

    Written from the blocks, one signal each (damping ignored, as in the paper's proof):
    outer PI on the angle error minus rate feedback (eq. 11), τ_ref = Ki_pos z_pos + Kp_pos e_φ − Kd_pos φ̇;
    torque feedback τ_a = A r² φ + B r Δp (eq. 3); inner PI (eq. 10), u = Ki_tau z_tau + Kp_tau e_τ;
    PCU T_C Δṗ = K_C u − Δp (eq. 4); joint J φ̈ = τ_a (eq. 5). numpy, not python-control's
    interconnect (the test's oracle, with which its poles agree): a robustness map's boundary
    takes 1600 of these, which interconnect's numerical linearisation made 14 s.
    """
    Ar2, Br, J, K_C, T_C = p.stiffness_nm_per_rad, p.torque_gain_nm_per_kgcm2, p.J, p.K_C, p.T_C
    # e_τ = τ_ref − τ_a as a row over the states, and its φ_ref input.
    e_tau = np.array([Ki_pos, 0.0, -Br, -(Kp_pos + Ar2), -Kd_pos])
    e_tau_ref = Kp_pos
    u = Kp_tau * e_tau + np.array([0.0, Ki_tau, 0.0, 0.0, 0.0])
    A = np.array(
        [
            [0.0, 0.0, 0.0, -1.0, 0.0],  # ż_pos = φ_ref − φ
            e_tau,  # ż_tau = e_τ
            K_C / T_C * u - np.array([0.0, 0.0, 1.0 / T_C, 0.0, 0.0]),  # PCU, eq. 4
            [0.0, 0.0, 0.0, 0.0, 1.0],
            [0.0, 0.0, Br / J, Ar2 / J, 0.0],  # eq. 5
        ]
    )
    B = np.array([[1.0], [e_tau_ref], [K_C / T_C * Kp_tau * e_tau_ref], [0.0], [0.0]])
    C = np.array([[0.0, 0.0, 0.0, 1.0, 0.0], [0.0, 0.0, Br, Ar2, 0.0], [0.0, 0.0, 1.0, 0.0, 0.0]])
    D = np.zeros((3, 1))
    return A, B, C, D


def cascade_closed_loop(
    p: JointParams, Kp_pos: float, Ki_pos: float, Kp_tau: float, Ki_tau: float, Kd_pos: float = 0.0
) -> ct.StateSpace:
    """Closed PI-PI cascade of Fig. 15 / Table 1 from φ_ref to (φ, τ_a, Δp), with 5 states.

    Outer loop: φ_ref − φ → position PI → τ_ref; inner loop: τ_ref − τ_a → torque PI → PCU (eq. 4)
    → Δp → joint. Damping is ignored, as in the paper's proof.
    """
    import control as ct

    return ct.ss(*cascade_matrices(p, Kp_pos, Ki_pos, Kp_tau, Ki_tau, Kd_pos), inputs="phi_ref",
                 outputs=["phi", "tau_a", "dp"], states=list(CASCADE_STATES), name="cascade")  # fmt: skip


def hurwitz_matrix(coeffs: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """n×n Hurwitz matrix of a0 sⁿ + … + an, as in the paper: H[i, j] = a_(2j − i), 1-based."""
    a = np.asarray(coeffs, dtype=float)
    n = a.size - 1
    H = np.zeros((n, n))
    for i in range(1, n + 1):
        for j in range(1, n + 1):
            k = 2 * j - i
            if 0 <= k <= n:
                H[i - 1, j - 1] = a[k]
    return H


def hurwitz_minors(coeffs: npt.ArrayLike) -> list[float]:
    """Leading principal minors H1..Hn of the Hurwitz matrix (H1 = a1), for any degree n."""
    H = hurwitz_matrix(coeffs)
    return [float(np.linalg.det(H[:k, :k])) for k in range(1, H.shape[0] + 1)]


def damping_min(poles: npt.NDArray[np.complex128]) -> float:
    """The least ζ = −Re/|p| over the poles; a pole at the origin counts as undamped (ζ = 0)."""
    magnitude = np.abs(poles)
    ratios = np.where(magnitude > 0.0, -poles.real / np.where(magnitude > 0.0, magnitude, 1.0), 0.0)
    return float(np.min(ratios))


def cascade_stability(
    p: JointParams, Kp_pos: float, Ki_pos: float, Kp_tau: float, Ki_tau: float, Kd_pos: float = 0.0
) -> CascadeStability:
    """Hurwitz test (eq. 16) of the linear cascade, with its poles and least damping ratio.

    The characteristic polynomial is the closed loop's, scaled so a0 = J T_C as in eq. 15.
    """
    A, _, _, _ = cascade_matrices(p, Kp_pos, Ki_pos, Kp_tau, Ki_tau, Kd_pos)
    poles = np.linalg.eigvals(A).astype(np.complex128)
    char_poly = np.real(np.poly(poles)) * (p.J * p.T_C)
    minors = hurwitz_minors(char_poly)
    stable = bool(np.all(char_poly > 0.0) and all(h > 0.0 for h in minors))
    return CascadeStability(
        char_poly=char_poly.tolist(),
        hurwitz_minors=minors,
        poles=sorted_pairs(poles),
        damping_min=damping_min(poles),
        stable=stable,
    )


GAIN_RESOLUTION = 1e-12
"""A gain smaller than this is absent: its term moves Δp by less than 1e-15 kg/cm² per encoder step,
and as a transfer function coefficient scipy reads it as a leading zero ("badly conditioned")."""


def pid_tf(Kp: float, Ki: float, Kd: float, Tf_s: float = 0.005) -> ct.TransferFunction:
    """PID of eq. 9 with a filtered derivative: Kp + Ki/s + Kd s / (1 + Tf s); absent terms add no pole."""
    import control as ct

    if Tf_s <= 0.0:
        raise ValueError("the derivative filter time Tf_s must be positive")
    Kp, Ki, Kd = (0.0 if abs(k) < GAIN_RESOLUTION else k for k in (Kp, Ki, Kd))
    controller = ct.tf([Kp], [1.0])
    if Ki != 0.0:
        controller = controller + ct.tf([Ki], [1.0, 0.0])
    if Kd != 0.0:
        controller = controller + ct.tf([Kd, 0.0], [Tf_s, 1.0])
    return controller


def plant_tf(p: JointParams) -> ct.TransferFunction:
    """What the PID drives (Fig. 11): PCU (eq. 4) in series with the damped joint (eq. 8)."""
    return pcu_tf(p) * joint_tf(p)


def pid_loop(p: JointParams, Kp: float, Ki: float, Kd: float, Tf_s: float = 0.005) -> ct.TransferFunction:
    """Closed PID loop φ_ref → φ with unity feedback of the encoder angle (Fig. 11)."""
    import control as ct

    return ct.feedback(pid_tf(Kp, Ki, Kd, Tf_s) * plant_tf(p), 1)


def pid_stability(p: JointParams, Kp: float, Ki: float, Kd: float, Tf_s: float = 0.005) -> PidStability:
    """Closed-loop poles and ct.stability_margins of the PID loop's open loop."""
    import control as ct

    open_loop = pid_tf(Kp, Ki, Kd, Tf_s) * plant_tf(p)
    poles = np.asarray(ct.feedback(open_loop, 1).poles(), dtype=complex)
    gm, pm, _sm, wpc, wgc, _wms = ct.stability_margins(open_loop)
    gain_margin = _finite_or_none(gm)
    if gain_margin is not None and gain_margin <= 0.0:
        gain_margin = None
    return PidStability(
        poles=sorted_pairs(poles),
        damping_min=damping_min(poles),
        stable=bool(np.all(poles.real < 0.0)),
        gain_margin=gain_margin,
        gain_margin_db=None if gain_margin is None else 20.0 * math.log10(gain_margin),
        phase_margin_deg=_finite_or_none(pm),
        crossover_rad_s=_finite_or_none(wgc),
        phase_crossover_rad_s=_finite_or_none(wpc),
    )


def ultimate_gain_linear(p: JointParams) -> UltimateGain:
    """P-only ultimate gain (the gain margin) and period 2π/ω₁₈₀ of the linear PCU × joint plant."""
    import control as ct

    gm, _pm, _sm, wpc, _wgc, _wms = ct.stability_margins(plant_tf(p))
    if not (math.isfinite(gm) and math.isfinite(wpc) and wpc > 0.0):
        raise ValueError("the linear plant has no phase crossover: no finite ultimate gain")
    return UltimateGain(K_crit=float(gm), T_crit_s=2.0 * math.pi / float(wpc), omega_crit_rad_s=float(wpc))
