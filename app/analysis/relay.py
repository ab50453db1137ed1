"""Relay auto-tuning (Åström–Hägglund): K_crit and T_crit from a relay experiment's limit cycle.

A relay of amplitude d with hysteresis ε on the error holds the loop in a limit cycle at the
frequency where the plant's phase is −180°, with amplitude a. The describing function of the
relay gives the ultimate gain K_crit = 4d / (π √(a² − ε²)) and the cycle's period is T_crit;
Ziegler–Nichols (section 4.1 of the paper) turns them into PID gains.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict

from app.analysis.tuning import ziegler_nichols


class RelayEstimate(BaseModel):
    """What a relay run says about the loop, and the gains it proposes."""

    model_config = ConfigDict(frozen=True)

    K_crit: float  # (kg/cm²)/rad: the P gain at the edge of stability
    T_crit_s: float
    amplitude_rad: float
    relay_dp_kgcm2: float
    cycles: int
    zn_pid: dict[str, float]
    zn_pi: dict[str, float]


def relay_estimate(
    t_s: npt.NDArray[np.float64],
    reference_rad: npt.NDArray[np.float64],
    angle_rad: npt.NDArray[np.float64],
    dp_cmd_kgcm2: npt.NDArray[np.float64],
    settle_s: float,
    hysteresis_rad: float,
) -> RelayEstimate | None:
    """The estimate from the cycles after settle_s, or None without at least two whole cycles.

    The relay's switching instants are read off the Δp command (it jumps by 2d), which is
    noise-free; the amplitude is half the angle's peak-to-peak over each whole cycle.
    """
    keep = t_s >= t_s[0] + settle_s
    t, ref, angle, dp = t_s[keep], reference_rad[keep], angle_rad[keep], dp_cmd_kgcm2[keep]
    if t.size < 4:
        return None
    hi, lo = float(np.max(dp)), float(np.min(dp))
    d = 0.5 * (hi - lo)
    if not d > 0.0:
        return None
    upper = dp > 0.5 * (hi + lo)
    rising = np.flatnonzero(upper[1:] & ~upper[:-1]) + 1  # the relay switched to +d
    if rising.size < 3:
        return None
    periods = np.diff(t[rising])
    amplitudes = []
    for a, b in itertools.pairwise(rising):
        e = ref[a:b] - angle[a:b]
        amplitudes.append(0.5 * float(np.max(e) - np.min(e)))
    amp = float(np.median(amplitudes))
    if amp <= 0.0:  # the relay switched but the error did not swing (a joint that held): no estimate
        return None
    eff = math.sqrt(max(amp * amp - hysteresis_rad * hysteresis_rad, (0.1 * amp) ** 2))
    k_crit = 4.0 * d / (math.pi * eff)
    t_crit = float(np.median(periods))
    return RelayEstimate(
        K_crit=k_crit,
        T_crit_s=t_crit,
        amplitude_rad=amp,
        relay_dp_kgcm2=d,
        cycles=int(periods.size),
        zn_pid=ziegler_nichols(k_crit, t_crit, "PID").model_dump(),
        zn_pi=ziegler_nichols(k_crit, t_crit, "PI").model_dump(),
    )
