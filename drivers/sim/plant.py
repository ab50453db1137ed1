"""The compiled plant: two Bridgestone muscles on a chain wheel, PCU lags, friction, sensors.

Pure functions over float64 vectors (python-control's `update(t, x, u, params)` idea), so
one implementation serves the real-time sim driver and the headless runner. Compiled with
numba; `cache=True` keeps the compile out of every run after the first.
"""

from __future__ import annotations

import enum
import math

import numpy as np
import numpy.typing as npt

from drivers.jit import jit
from drivers.params import KGCM2_TO_PA
from drivers.protocol import S
from drivers.sim.params import P

Vec = npt.NDArray[np.float64]


@enum.unique
class X(enum.IntEnum):
    """Plant state layout."""

    PHI = 0  # joint angle, rad
    OMEGA = 1  # joint velocity, rad/s
    P1 = 2  # muscle 1 pressure, kg/cm²
    P2 = 3  # muscle 2 pressure, kg/cm²
    Z = 4  # Dahl friction torque state, N·m
    T = 5  # simulated time, s
    TAU = 6  # actuator torque at the last substep, N·m (what the force sensors see)


N_STATE = len(X)

# Array elements are read unconditionally, at the top: a read inside a branch keeps numba's
# reference counting in the loop (see app/control/compiled.py).


def new_state(pp: npt.NDArray[np.float64], angle_rad: float = 0.0) -> npt.NDArray[np.float64]:
    """Plant at rest at co-contraction: both muscles at p0, no friction stored."""
    x = np.zeros(N_STATE)
    x[X.PHI] = angle_rad
    x[X.P1] = pp[P.P0]
    x[X.P2] = pp[P.P0]
    return x


@jit
def muscle_coefficients(pp: npt.NDArray[np.float64], t: float) -> tuple[float, float]:
    """(a·D0², b·D0²) at plant time t: the drift moves them linearly over DRIFT_S, then holds."""
    ad2 = pp[P.AD2]
    bd2 = pp[P.BD2]
    drift_s = pp[P.DRIFT_S]
    ad2_end = pp[P.AD2_END]
    bd2_end = pp[P.BD2_END]
    if drift_s <= 0.0:
        return ad2, bd2
    share = min(max(t / drift_s, 0.0), 1.0)
    return ad2 + (ad2_end - ad2) * share, bd2 + (bd2_end - bd2) * share


@jit
def muscle_forces(phi: float, p1: float, p2: float, pp: npt.NDArray[np.float64], t: float = 0.0) -> tuple[float, float]:
    """Eq. 1 for both muscles at plant time t: F = D0² p [a (1 − ε)² − b], never pushing (F ≥ 0).

    Muscle 1 lengthens with φ (l₁ = l₀ + rφ), muscle 2 shortens (l₂ = l₀ − rφ).
    """
    ad2, bd2 = muscle_coefficients(pp, t)
    x = pp[P.R] * phi / pp[P.LMAX]
    one_m_eps1 = 1.0 - (pp[P.EPS0] - x)
    one_m_eps2 = 1.0 - (pp[P.EPS0] + x)
    f1 = p1 * KGCM2_TO_PA * (ad2 * one_m_eps1 * one_m_eps1 - bd2)
    f2 = p2 * KGCM2_TO_PA * (ad2 * one_m_eps2 * one_m_eps2 - bd2)
    return max(f1, 0.0), max(f2, 0.0)


@jit
def dissipative_torque(omega: float, z: float, pp: npt.NDArray[np.float64]) -> float:
    """Damping that opposes motion (eq. 3's C φ̇³ + D φ̇, sign per NOTES item 1) and friction z."""
    return -(pp[P.C] * omega * omega * omega + pp[P.D] * omega) - z


@jit
def advance(x: npt.NDArray[np.float64], pp: npt.NDArray[np.float64], dp_cmd: float, period_s: float) -> None:
    """Advance the plant by period_s with the Δp command held (zero-order hold), in place.

    Per substep: PCU pressures by their exact first-order solution (eq. 4), then
    semi-implicit Euler for J φ̈ = τ (eq. 5) with the forces at the mid-substep pressures,
    then the Dahl friction state by its exact solution for the new velocity; a hard stop at
    the joint limit absorbs the impact.
    """
    n = int(pp[P.SUBSTEPS])
    h = period_s / n
    dp = dp_cmd
    if not math.isfinite(dp):
        dp = 0.0  # the valve never sees NaN; the loop's supervisor trips on it
    dpmax = pp[P.DPMAX]
    dp = min(max(dp, -dpmax), dpmax)
    kc = pp[P.KC]
    p1_ref = kc * (pp[P.P0] - dp)
    p2_ref = kc * (pp[P.P0] + dp)
    decay = math.exp(-h / pp[P.TC])
    half_decay = math.exp(-0.5 * h / pp[P.TC])
    pmin = pp[P.PMIN]
    pmax = pp[P.PMAX]
    r = pp[P.R]
    inv_j = 1.0 / pp[P.J]
    phimax = pp[P.PHIMAX]
    fc = pp[P.HYST_FC]
    sigma = pp[P.HYST_SIGMA]
    clamped = pp[P.CLAMPED] != 0.0
    clamp_angle = pp[P.CLAMP_ANGLE]
    phi = x[X.PHI]
    omega = x[X.OMEGA]
    p1 = x[X.P1]
    p2 = x[X.P2]
    z = x[X.Z]
    t = x[X.T]
    tau = 0.0
    for _ in range(n):
        # The forces use the pressures at mid-substep (their exact lag solution there), which
        # keeps the pressure–angle coupling second-order accurate at no extra cost.
        p1_mid = min(max(p1_ref + (p1 - p1_ref) * half_decay, pmin), pmax)
        p2_mid = min(max(p2_ref + (p2 - p2_ref) * half_decay, pmin), pmax)
        p1 = min(max(p1_ref + (p1 - p1_ref) * decay, pmin), pmax)
        p2 = min(max(p2_ref + (p2 - p2_ref) * decay, pmin), pmax)
        f1, f2 = muscle_forces(phi, p1_mid, p2_mid, pp, t)
        t += h
        tau = (f2 - f1) * r + dissipative_torque(omega, z, pp)
        if clamped:
            phi = clamp_angle
            omega = 0.0
        else:
            omega += h * tau * inv_j
            phi += h * omega
            if phi > phimax:
                phi = phimax
                omega = min(omega, 0.0)
            elif phi < -phimax:
                phi = -phimax
                omega = max(omega, 0.0)
        if fc > 0.0:
            # Dahl: dz/dt = σ (φ̇ − |φ̇| z / Fc); linear in z for a held φ̇, so solved exactly.
            rate = sigma * abs(omega) / fc
            if rate > 0.0:
                z_ss = fc if omega > 0.0 else -fc
                z = z_ss + (z - z_ss) * math.exp(-rate * h)
        else:
            z = 0.0
    x[X.PHI] = phi
    x[X.OMEGA] = omega
    x[X.P1] = p1
    x[X.P2] = p2
    x[X.Z] = z
    x[X.T] += period_s
    x[X.TAU] = tau


@jit
def sense(x: Vec, pp: Vec, noise: Vec, k: int, out: Vec) -> None:
    """Sample the sensors into a frame (layout S): encoder, two pressures, two forces.

    The encoder rounds to its steps; the pressure and force sensors add noise scaled from
    the four standard normals noise[k:k+4] (p1, p2, F1, F2), drawn by the caller from its
    seeded generator. The dissipative torque is shared by both force sensors so that
    (F₂ − F₁) r is the actuator torque the joint feels.
    """
    res = pp[P.ENC_RES]
    phi = x[X.PHI]
    sp = pp[P.NOISE_P]
    sf = pp[P.NOISE_F]
    out[S.ANGLE] = math.floor(phi / res + 0.5) * res
    out[S.ANGLE_TRUE] = phi
    out[S.P1] = x[X.P1] + sp * noise[k]
    out[S.P2] = x[X.P2] + sp * noise[k + 1]
    f1, f2 = muscle_forces(phi, x[X.P1], x[X.P2], pp, x[X.T])
    half = 0.5 * dissipative_torque(x[X.OMEGA], x[X.Z], pp) / pp[P.R]
    out[S.F1] = f1 - half + sf * noise[k + 2]
    out[S.F2] = f2 + half + sf * noise[k + 3]
    out[S.DEVICE_T] = x[X.T]


N_NOISE = 4
"""Standard normals one sensor sample uses."""


@jit
def static_torque(phi: float, dp: float, pp: npt.NDArray[np.float64], t: float = 0.0) -> float:
    """Actuator torque at rest for a held Δp (both muscles settled) at plant time t: r (F₂ − F₁)."""
    f1, f2 = muscle_forces(phi, pp[P.P0] - dp, pp[P.P0] + dp, pp, t)
    return (f2 - f1) * pp[P.R]
