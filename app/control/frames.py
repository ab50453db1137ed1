"""Compiled glue shared by the headless engine and the real-time loop.

Sensor frame → controller measurement, the open-loop override, and the recorded sample:
written once so both paths record the same channels the same way.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from app.channels import (
    K_ADAPT_A,
    K_ADAPT_F,
    K_ANGLE,
    K_ANGLE_TRUE,
    K_DP,
    K_FAULT,
    K_J,
    K_P1,
    K_P2,
    K_REF,
    K_T,
    K_TAU_EST,
    K_TAU_MEAS,
    K_TAU_REF,
    K_VEL,
)
from app.control.layout import C, Law, M, R, Y
from drivers.jit import jit
from drivers.protocol import S

Vec = npt.NDArray[np.float64]
Vec2 = npt.NDArray[np.float64]  # 2-D


@jit
def frame_to_meas(s: Vec, m: Vec, y: Vec) -> None:
    """Sensor frame → controller measurement: angle, pressures, torque (F₂ − F₁) r."""
    y[Y.ANGLE] = s[S.ANGLE]
    y[Y.P1] = s[S.P1]
    y[Y.P2] = s[S.P2]
    y[Y.TORQUE] = (s[S.F2] - s[S.F1]) * m[M.R]


@jit
def open_loop(tripped: bool, dp_max: float, dp_law: float, dp_plan: float) -> float:
    """An identification plan's Δp replaces the law's, unless tripped; always within ±dp_max.

    Scalars only: it is called inside a branch, where array arguments would keep numba's
    reference counting in the loop.
    """
    dp = dp_law if tripped or not np.isfinite(dp_plan) else dp_plan
    return min(max(dp, -dp_max), dp_max)


@jit
def record_sample(out: Vec2, k: int, t: float, r: Vec, s: Vec, y: Vec, cs: Vec, dp: float, inertia: float) -> None:
    """Row k of out: one sample of app.channels.

    Takes the whole table and an index, not a row: a row view made per tick would cost
    numba's reference counting on every call.
    """
    out[k, K_T] = t
    out[k, K_REF] = r[R.ANGLE]
    out[k, K_ANGLE] = s[S.ANGLE]
    out[k, K_ANGLE_TRUE] = s[S.ANGLE_TRUE]
    out[k, K_VEL] = cs[C.VEL]
    out[k, K_DP] = dp
    out[k, K_P1] = s[S.P1]
    out[k, K_P2] = s[S.P2]
    out[k, K_TAU_EST] = cs[C.TAU_EST]
    out[k, K_TAU_MEAS] = y[Y.TORQUE]
    out[k, K_TAU_REF] = cs[C.TAU_REF]
    out[k, K_J] = inertia
    out[k, K_FAULT] = cs[C.FAULT]
    adaptive = int(cs[C.LAW]) == Law.PI_MBPI_ADAPTIVE
    th_a = cs[C.TH_A]
    th_f = cs[C.TH_F]
    out[k, K_ADAPT_A] = th_a if adaptive else np.nan
    out[k, K_ADAPT_F] = th_f if adaptive else np.nan
