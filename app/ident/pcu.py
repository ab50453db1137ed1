"""The pressure control unit (eq. 4): a first-order lag T_C ṗ + p = K_C p_ref, with a dead time.

Fitted on the commanded Δp and the measured one, (p₂ − p₁)/2, by simulating the lag exactly
(zero-order hold) and minimising the output error with scipy.optimize.least_squares.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares
from scipy.signal import lfilter

from app.ident.fit import Estimate, at_bound, estimates
from app.ident.signals import RunSignals

Vec = npt.NDArray[np.float64]

NAMES = ("T_C", "K_C", "dead_time_s")
LOWER = np.array([1e-3, 0.01, 0.0])
UPPER = np.array([10.0, 100.0, 0.5])


@dataclass(frozen=True)
class PcuFit:
    """T_C (s), K_C and the dead time (s), with the parameters left on a bound."""

    T_C: Estimate
    K_C: Estimate
    dead_time_s: Estimate
    at_bound: tuple[str, ...] = ()
    residual_kgcm2: Vec = field(default_factory=lambda: np.zeros(0), repr=False)


def simulate_pcu(t_s: Vec, dp_cmd: Vec, dp0: float, T_C: float, K_C: float, dead_time_s: float) -> Vec:
    """Eq. 4 discretised exactly for a held input: y[k+1] = a y[k] + (1 − a) K_C u(t_k − θ)."""
    dt = float(t_s[1] - t_s[0]) if t_s.size > 1 else 5e-4
    u = np.interp(t_s - dead_time_s, t_s, dp_cmd, left=dp_cmd[0]) if dead_time_s > 0.0 else dp_cmd
    a = math.exp(-dt / T_C)
    # y[k] = a y[k−1] + (1 − a) K_C u[k−1]: the output at k sees the input held since k − 1;
    # with b₀ = 0 the filter's state is y[0] itself.
    y, _ = lfilter([0.0, (1.0 - a) * K_C], [1.0, -a], u, zi=np.array([dp0]))
    return np.asarray(y, dtype=np.float64)


def fit_pcu(runs: list[RunSignals]) -> PcuFit:
    """T_C, K_C and the dead time from one or more runs (their residuals stacked)."""

    def residuals(theta: Vec) -> Vec:
        parts = []
        for run in runs:
            y = run.dp_meas_kgcm2
            parts.append(simulate_pcu(run.t_s, run.dp_cmd_kgcm2, float(y[0]), *theta) - y)
        return np.concatenate(parts)

    x0 = np.array([0.1, 1.0, 0.005])
    res = least_squares(residuals, x0, bounds=(LOWER, UPPER), x_scale=np.array([0.1, 1.0, 0.01]), method="trf")
    est = estimates(res, NAMES)
    # No dead time is a finding, not a fit stuck on its bound.
    bound = tuple(n for n in at_bound(res, NAMES) if not (n == "dead_time_s" and res.x[2] < UPPER[2] / 2))
    return PcuFit(est["T_C"], est["K_C"], est["dead_time_s"], bound, np.asarray(res.fun))
