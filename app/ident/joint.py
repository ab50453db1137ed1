"""The actuator and joint (eq. 3, 5) with the tube's friction: J φ̈ = A r² φ + B r Δp − C φ̇³ − D φ̇ − z.

Damping opposes motion (NOTES.md item 1). z is Dahl friction, dz/dt = σ (φ̇ − |φ̇| z / F_c):
the cord-and-tube hysteresis the paper's static characteristic shows. Left out, its ±F_c
dominates a slow record and biases A and B by tens of percent, so it is identified alongside.

The fit is an equation-error one on filtered derivatives (Savitzky–Golay): the joint torque,
measured as (F₂ − F₁) r where the rig has force sensors, else J φ̈ with J given (geometry),
is linear in A r², B r, C, D once z is known, and z follows from the measured φ̇ for given
(F_c, σ). So the linear part is solved exactly inside a two-parameter search over (F_c, σ)
(variable projection), then every parameter refined together by
scipy.optimize.least_squares, whose Jacobian gives the standard errors. With force sensors,
J then follows from J φ̈ = τ.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from app.ident.fit import Estimate, at_bound, estimates, long_run_factor
from app.ident.signals import RunSignals, smooth
from drivers.jit import jit
from drivers.params import JointParams

Vec = npt.NDArray[np.float64]

NAMES = ("k_nm_per_rad", "g_nm_per_kgcm2", "C", "D", "hysteresis", "hysteresis_stiffness")
"""k = A r² and g = B r (the products the data determines), C, D, Dahl's F_c (N·m) and σ (N·m/rad)."""
LOWER = np.array([-1e4, 1e-4, 0.0, 0.0, 0.0, 1.0])
UPPER = np.array([-1e-4, 1e4, 10.0, 100.0, 10.0, 1e5])
EDGE = 50
"""Samples dropped at each end of a run: the smoothing's edges."""
SUBSTEPS = 2
"""Integration steps per 2 kHz sample (4 kHz: ω_n h ≈ 0.01 for the stiffest rig in ±30 %)."""


@dataclass(frozen=True)
class JointFit:
    """A r², B r, C, D, friction and J with their errors; `source` says where the torque came from."""

    k: Estimate
    g: Estimate
    C: Estimate
    D: Estimate
    hysteresis: Estimate
    hysteresis_stiffness: Estimate
    J: Estimate
    source: str
    at_bound: tuple[str, ...] = ()
    residual_nm: Vec = field(default_factory=lambda: np.zeros(0), repr=False)


@jit
def _dahl_step(z: float, omega: float, fc: float, sigma: float, h: float) -> float:
    """Dahl's z after h s at a held φ̇: linear in z, so solved exactly (as the simulator does)."""
    if fc <= 0.0:
        return 0.0
    rate = sigma * abs(omega) / fc
    if rate <= 0.0:
        return z
    z_ss = fc if omega > 0.0 else -fc
    return z_ss + (z - z_ss) * math.exp(-rate * h)


@jit
def dahl_friction(omega: Vec, dt: float, fc: float, sigma: float) -> Vec:
    """z along a measured velocity record, starting unloaded."""
    z = np.empty(omega.size)
    zz = 0.0
    for i in range(omega.size):
        zz = _dahl_step(zz, omega[i], fc, sigma, dt)
        z[i] = zz
    return z


@jit
def simulate_joint(dp: Vec, dt: float, phi0: float, omega0: float, J: float, k: float, g: float, C: float,
                   D: float, fc: float, sigma: float) -> Vec:  # fmt: skip
    """Eq. 3 and 5 with Dahl friction, semi-implicit Euler with SUBSTEPS per sample, Δp held."""
    n = dp.size
    out = np.empty(n)
    phi = phi0
    omega = omega0
    z = 0.0
    h = dt / SUBSTEPS
    inv_j = 1.0 / J
    for i in range(n):
        out[i] = phi
        u = dp[i]
        for _ in range(SUBSTEPS):
            tau = k * phi + g * u - C * omega * omega * omega - D * omega - z
            omega += h * tau * inv_j
            phi += h * omega
            z = _dahl_step(z, omega, fc, sigma, h)
    return out


@dataclass(frozen=True)
class _Record:
    """One run's smoothed signals, its velocity whole (for z) and the torque target, edges trimmed."""

    dt_s: float
    omega_full: Vec
    x: Vec  # regressors φ, Δp, −φ̇³, −φ̇
    acc: Vec
    target: Vec

    def friction(self, fc: float, sigma: float) -> Vec:
        return dahl_friction(self.omega_full, self.dt_s, fc, sigma)[EDGE:-EDGE]


def _record(run: RunSignals, torque: Callable[[Vec, Vec], Vec]) -> _Record:
    dt = run.dt_s
    phi = smooth(run.angle_rad, dt)
    omega = smooth(run.angle_rad, dt, 1)
    acc = smooth(run.angle_rad, dt, 2)
    dp = smooth(run.dp_meas_kgcm2, dt)
    tau = smooth(np.nan_to_num(run.torque_meas_nm), dt)
    cut = slice(EDGE, -EDGE)
    x = np.column_stack([phi[cut], dp[cut], -(omega[cut] ** 3), -omega[cut]])
    return _Record(dt, omega, x, acc[cut], torque(tau[cut], acc[cut]))


def _residuals(theta: Vec, records: list[_Record]) -> Vec:
    """Model torque minus the target, every run stacked."""
    lin = theta[:4]
    return np.concatenate([r.x @ lin - r.friction(theta[4], theta[5]) - r.target for r in records])


def _projected(q: Vec, records: list[_Record]) -> tuple[Vec, Vec]:
    """For friction exp(q) = (F_c, σ): the best linear part and its residuals (variable projection)."""
    fc, sigma = np.exp(q)
    z = [r.friction(fc, sigma) for r in records]
    x = np.concatenate([r.x for r in records])
    y = np.concatenate([r.target + zi for r, zi in zip(records, z, strict=True)])
    lin, *_ = np.linalg.lstsq(x, y, rcond=None)
    return lin, x @ lin - y


def _output_error(theta: Vec, inputs: list[tuple[Vec, float, float, Vec]], J: float | None) -> Vec:
    """The model's simulated angle minus the measured one, every run stacked (output error).

    Each input is (Δp, dt, the inertia added to the joint for that run, the angle); J None: J is
    the last parameter of theta (estimated from runs with different known added inertias).
    """
    k, g, c, d, fc, sigma = theta[:6]
    j = float(theta[6]) if J is None else J
    return np.concatenate([simulate_joint(dp, dt, float(angle[0]), 0.0, j + dj, k, g, c, d, fc, sigma) - angle
                           for dp, dt, dj, angle in inputs])  # fmt: skip


def fit_joint(runs: list[RunSignals], J_kgm2: float | None) -> JointFit:
    """A r², B r, C, D and the friction from the runs (each starting at rest).

    J is estimated when every run has force sensors, else J_kgm2 (required) is taken.
    1. equation error: the torque (measured, or J φ̈) against the model, by variable projection;
    2. output error: the model simulated on the measured Δp against the measured angle, from 1.
    The equation error alone is biased (φ̇ and φ̈ from a quantised encoder are noisy regressors
    and the friction state follows their sign); the output error is not.
    """
    sensors = all(run.has_force_sensors for run in runs)
    loaded = any(run.added_inertia_kgm2 > 0.0 for run in runs) and any(run.added_inertia_kgm2 == 0.0 for run in runs)
    if not sensors and J_kgm2 is None and not loaded:
        raise ValueError("J: no force sensors: give the joint's inertia (--model J=…), or a run with a known "
                         "added inertia (--added-inertia RUN_ID=KGM2) beside one without")  # fmt: skip
    records = [_record(run, lambda tau, acc: tau) for run in runs]
    estimate_j = False
    if sensors:
        inertia = _inertia(runs)
        source = "force sensors"
    else:
        start_j = float(J_kgm2) if J_kgm2 is not None else JointParams().J
        inertia = Estimate(start_j, None)
        records = [_Record(r.dt_s, r.omega_full, r.x, r.acc, (start_j + run.added_inertia_kgm2) * r.acc)
                   for r, run in zip(records, runs, strict=True)]  # fmt: skip
        estimate_j = loaded
        source = "added inertia" if loaded else "J given"
    search = least_squares(lambda q: _projected(q, records)[1], np.log([0.1, 50.0]),
                           bounds=(np.log([1e-4, 1.0]), np.log([10.0, 1e5])), method="trf")  # fmt: skip
    lin, _ = _projected(search.x, records)
    margin = 1e-6 * (UPPER - LOWER)
    x0 = np.clip(np.concatenate([lin, np.exp(search.x)]), LOWER + margin, UPPER - margin)
    inputs = [(smooth(run.dp_meas_kgcm2, run.dt_s), run.dt_s, run.added_inertia_kgm2, run.angle_rad) for run in runs]
    names: tuple[str, ...] = NAMES
    lower, upper = LOWER, UPPER
    if estimate_j:  # J joins the output error: the runs' different inertias pin the scale of the rest
        names, lower, upper = (*NAMES, "J"), np.append(LOWER, 1e-5), np.append(UPPER, 10.0)
        x0 = np.append(x0, inertia.value)
    res = least_squares(_output_error, x0, args=(inputs, None if estimate_j else inertia.value),
                        bounds=(lower, upper), x_scale=np.abs(x0) + 1e-6, method="trf", ftol=1e-7,
                        xtol=1e-7)  # fmt: skip
    est = estimates(res, names)
    if estimate_j:
        inertia = est["J"]
    bound = tuple(n for n in at_bound(res, names) if n not in ("C", "hysteresis"))  # 0 is a valid C, F_c
    torque_residual = _residuals(res.x[:6], records)
    return JointFit(est["k_nm_per_rad"], est["g_nm_per_kgcm2"], est["C"], est["D"], est["hysteresis"],
                    est["hysteresis_stiffness"], inertia, source, bound, torque_residual)  # fmt: skip


INERTIA_SIGMA_S = 0.03
"""The Gaussian J φ̈ = τ is compared through, s: both sides pass the same filter, so its width
costs nothing, while a narrow one lets in what a 2 kHz sample of a fast friction transient
aliases (J came out 8 % low at 4 ms, 0.3 % at 30 ms on the simulator)."""


def _inertia(runs: list[RunSignals]) -> Estimate:
    """J from J φ̈ = τ, regressing φ̈ on τ (the measured torque is the clean variable: φ̈ from a
    quantised encoder is noisy, and noise in a regressor would bias J low), with its error.
    Runs with an added inertia are each solved alone and that inertia taken off."""
    if any(r.added_inertia_kgm2 for r in runs):
        each = [(_inertia([replace(r, added_inertia_kgm2=0.0)]), r.added_inertia_kgm2) for r in runs]
        weights = [1.0 / max(e.stderr or 1e-12, 1e-12) ** 2 for e, _ in each]
        j = sum(w * (e.value - dj) for w, (e, dj) in zip(weights, each, strict=True)) / sum(weights)
        return Estimate(j, math.sqrt(1.0 / sum(weights)))
    edge = int(4 * INERTIA_SIGMA_S / runs[0].dt_s)
    acc = np.concatenate([_trim(smooth(r.angle_rad, r.dt_s, 2, INERTIA_SIGMA_S), edge) for r in runs])
    tau = np.concatenate([_trim(smooth(r.torque_meas_nm, r.dt_s, 0, INERTIA_SIGMA_S), edge) for r in runs])
    denom = float(acc @ tau)
    if denom <= 0.0:
        return Estimate(float("nan"), None)
    inv_j = denom / float(tau @ tau)
    r = inv_j * tau - acc
    s2 = float(r @ r) / max(acc.size - 1, 1) * long_run_factor(r)
    inv_se = math.sqrt(s2 / float(tau @ tau))
    return Estimate(1.0 / inv_j, inv_se / inv_j**2)  # delta method: se(J) = se(1/J) / (1/J)²


def _trim(x: Vec, n: int) -> Vec:
    """x without its first and last n samples (the filter's edges)."""
    return x[n:-n] if x.size > 2 * n + 10 else x
