"""What every fit reports: parameters with uncertainty, the fit %, residual whiteness.

The fit % is the System Identification Toolbox's NRMSE convention,
100 · (1 − ‖y − ŷ‖ / ‖y − ȳ‖). Standard errors come from the Jacobian at the optimum of
scipy.optimize.least_squares, inflated by the residuals' long-run variance (their
autocorrelation), so coloured residuals of a 2 kHz record do not make them look exact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import OptimizeResult

Vec = npt.NDArray[np.float64]

Z95 = 1.959963984540054
"""The two-sided 95 % quantile of the normal distribution (the records hold thousands of samples)."""


@dataclass(frozen=True)
class Estimate:
    """One identified parameter: value, standard error and 95 % interval, in its SI unit."""

    value: float
    stderr: float | None

    @property
    def ci95(self) -> tuple[float, float] | None:
        if self.stderr is None:
            return None
        return (self.value - Z95 * self.stderr, self.value + Z95 * self.stderr)

    def as_dict(self) -> dict[str, object]:
        ci = self.ci95
        return {"value": self.value, "stderr": self.stderr, "ci95": list(ci) if ci else None}

    def scaled(self, factor: float) -> Estimate:
        """The same estimate in another unit (value and error times factor)."""
        return Estimate(self.value * factor, None if self.stderr is None else self.stderr * abs(factor))


def fit_pct(y: Vec, y_hat: Vec) -> float | None:
    """NRMSE fit %: 100 (1 − ‖y − ŷ‖ / ‖y − ȳ‖); None where y does not vary."""
    y = np.asarray(y, dtype=np.float64)
    spread = float(np.linalg.norm(y - np.mean(y)))
    if y.size == 0 or spread == 0.0:
        return None
    return float(100.0 * (1.0 - np.linalg.norm(y - y_hat) / spread))


def autocorrelation(e: Vec, max_lag: int) -> Vec:
    """The normalised autocorrelation of e at lags 0..max_lag (FFT, biased estimator)."""
    e = np.asarray(e, dtype=np.float64) - np.mean(e)
    n = e.size
    size = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(e, size)
    acf = np.fft.irfft(f * np.conj(f), size)[: max_lag + 1]
    return acf / acf[0] if acf[0] > 0 else np.zeros(max_lag + 1)


def long_run_factor(e: Vec, max_lag: int = 200) -> float:
    """The variance inflation of coloured residuals: 1 + 2 Σ (1 − k/(L+1)) ρ_k (Bartlett), ≥ 1."""
    lag = min(max_lag, max(e.size // 4, 1))
    rho = autocorrelation(e, lag)[1:]
    weights = 1.0 - np.arange(1, lag + 1) / (lag + 1)
    return max(1.0, float(1.0 + 2.0 * np.sum(weights * rho)))


def whiteness(e: Vec, dt_s: float, lags: int = 25, every_s: float = 0.005) -> dict[str, object]:
    """The residual autocorrelation test on e sampled every `every_s`: the share of lags 1..lags
    inside the 99 % band ±2.58/√N; white when at least 95 % are (the toolbox's resid test)."""
    step = max(1, round(every_s / dt_s))
    x = np.asarray(e, dtype=np.float64)[::step]
    if x.size <= lags + 1:
        return {"lags": lags, "inside_pct": None, "white": None}
    rho = autocorrelation(x, lags)[1:]
    band = 2.58 / math.sqrt(x.size)
    inside = float(100.0 * np.mean(np.abs(rho) <= band))
    return {"lags": lags, "every_s": every_s, "inside_pct": inside, "white": inside >= 95.0,
            "max_abs_rho": float(np.max(np.abs(rho)))}  # fmt: skip


def estimates(res: OptimizeResult, names: tuple[str, ...]) -> dict[str, Estimate]:
    """Parameter estimates with standard errors from least_squares' Jacobian at the optimum.

    cov = s² (JᵀJ)⁻¹ with s² = Σ r² / (n − p), times the residuals' long-run factor; a singular
    JᵀJ (a parameter the data does not determine) leaves that error None.
    """
    jac = np.asarray(res.jac, dtype=np.float64)
    r = np.asarray(res.fun, dtype=np.float64)
    n, p = jac.shape
    dof = max(n - p, 1)
    s2 = float(r @ r) / dof * long_run_factor(r)
    try:
        cov = np.linalg.inv(jac.T @ jac) * s2
        se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        se = np.full(p, np.nan)
    return {
        name: Estimate(float(v), float(s) if math.isfinite(s) else None)
        for name, v, s in zip(names, res.x, se, strict=True)
    }


def at_bound(res: OptimizeResult, names: tuple[str, ...]) -> list[str]:
    """The parameters least_squares left on a bound (active_mask ≠ 0)."""
    mask = np.asarray(getattr(res, "active_mask", np.zeros(len(names))))
    return [name for name, m in zip(names, mask, strict=True) if m != 0]
