"""A run's signals as identification reads them: the input, the pressures, the angle, the torque.

Derivatives come from Gaussian derivative filters (scipy.ndimage.gaussian_filter1d), never from
raw differences: the encoder is quantised and the pressures are noisy. Every signal passes the
same Gaussian, so a linear relation between them (J φ̈ = τ) holds between their filtered forms
exactly: G″ ∗ φ is the filtered φ̈, not an estimate of it with its own frequency response.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.ndimage import gaussian_filter1d

from app.channels import TICK_HZ

Vec = npt.NDArray[np.float64]

SMOOTH_SIGMA_S = 0.004
"""The Gaussian's standard deviation, s (8 samples at 2 kHz): it passes the joint's resonance
(≈ 5 Hz, loses under 2 %) and suppresses the encoder's quantisation steps in φ̈."""


@dataclass(frozen=True)
class RunSignals:
    """One run's channels that identification uses, SI units except pressure (kg/cm²)."""

    run_id: str
    plan_kind: str
    plan: dict[str, object]
    t_s: Vec
    dp_cmd_kgcm2: Vec
    p1_kgcm2: Vec
    p2_kgcm2: Vec
    angle_rad: Vec
    torque_meas_nm: Vec
    added_inertia_kgm2: float = 0.0  # a known mass on the joint for this run (a second run for J)

    @property
    def dt_s(self) -> float:
        return 1.0 / TICK_HZ if self.t_s.size < 2 else float(np.median(np.diff(self.t_s)))

    @property
    def duration_s(self) -> float:
        return float(self.t_s.size * self.dt_s)

    @property
    def dp_meas_kgcm2(self) -> Vec:
        """The measured differential pressure: p₂ = p0 + Δp and p₁ = p0 − Δp, so Δp = (p₂ − p₁)/2."""
        return 0.5 * (self.p2_kgcm2 - self.p1_kgcm2)

    @property
    def has_force_sensors(self) -> bool:
        """Whether (F₂ − F₁) r was measured: finite and varying (a rig without sensors records NaN or 0)."""
        tau = self.torque_meas_nm
        return bool(tau.size and np.all(np.isfinite(tau)) and np.std(tau) > 1e-6)


def smooth(x: Vec, dt_s: float, deriv: int = 0, sigma_s: float = SMOOTH_SIGMA_S) -> Vec:
    """x, or its deriv-th time derivative, through the Gaussian of sigma_s (edges mirrored)."""
    sigma = sigma_s / dt_s
    if x.size < 8 * sigma:
        raise ValueError(f"the run is too short to filter ({x.size} samples; at least {int(8 * sigma)})")
    y = gaussian_filter1d(np.asarray(x, dtype=np.float64), sigma, order=deriv, mode="mirror")
    return np.asarray(y / dt_s**deriv, dtype=np.float64)
