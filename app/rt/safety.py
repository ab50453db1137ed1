"""The safety supervisor inside the loop: hardware-level checks on top of the control tick's.

The tick itself already trips on NaN readings, a non-finite reference and the angle limit.
This adds what needs memory across ticks: a sensor timeout (missing packets), a frozen
encoder, an implausible encoder jump, the pressure rate and range, driver errors and the
e-stop. Every trip goes through the one `trip` of the control laws: Δp ramped to 0, the
controller off, the cause and time latched until an explicit reset.
"""

from __future__ import annotations

import enum
import math

import numpy as np
import numpy.typing as npt

from app.control.compiled import trip
from app.control.layout import Fault, Y
from drivers.jit import jit
from drivers.params import JointParams
from drivers.protocol import Status


@enum.unique
class U(enum.IntEnum):
    """Supervisor state vector."""

    NODATA_S = 0  # time since the last fresh sensor packet, s
    ENC_LAST = 1  # encoder angle when it last changed, rad
    ENC_T = 2  # time since the encoder last changed, s
    DP_AT_ENC = 3  # measured Δp when the encoder last changed, kg/cm²
    P1_PREV = 4
    P2_PREV = 5
    P1_RATE = 6  # filtered pressure rates, (kg/cm²)/s
    P2_RATE = 7
    SEEN = 8  # 1 once a first valid frame arrived
    ANGLE_PREV = 9  # encoder angle of the last fresh frame, rad
    GAP_S = 10  # time since the last fresh frame (grows over missing packets), s


N_SUP = len(U)


@enum.unique
class Q(enum.IntEnum):
    """Supervisor configuration vector."""

    TIMEOUT_S = 0  # missing sensor packets for longer than this trip
    FREEZE_S = 1  # encoder unchanged for longer than this ...
    FREEZE_DP = 2  # ... while the measured Δp moved by more than this (kg/cm²) trips
    JUMP_RAD = 3  # an encoder change larger than this in one tick trips
    PRATE_MAX = 4  # filtered muscle pressure rate above this trips, (kg/cm²)/s
    PRATE_TAU_S = 5  # filter of the pressure rate, s
    P_MIN = 6  # muscle pressure range, kg/cm²
    P_MAX = 7
    DP_MAX = 8  # measured |Δp| above this trips, kg/cm²
    CLAMPED = 9  # 1 when the joint is clamped on purpose (no frozen-encoder check)


N_SUPCFG = len(Q)


def supervisor_config(
    p: JointParams,
    timeout_s: float = 0.01,
    freeze_s: float = 0.25,
    freeze_dp_kgcm2: float = 0.4,
    jump_rad: float = 0.05,
    pressure_rate_max: float = 60.0,
) -> npt.NDArray[np.float64]:
    """Thresholds from the joint's parameters.

    The valves (eq. 4) move a pressure at most by its full 4 kg/cm² swing over T_C, about
    24 (kg/cm²)/s at T_C = 0.17 s; 60 leaves room for noise and a faster PCU. A Δp change
    of 0.4 kg/cm² would move a free joint by ≈ 0.15 rad (K_J · 0.4), hundreds of encoder
    steps, so an encoder that does not move at all through it has stopped.
    """
    q = np.zeros(N_SUPCFG)
    q[Q.TIMEOUT_S] = timeout_s
    q[Q.FREEZE_S] = freeze_s
    q[Q.FREEZE_DP] = freeze_dp_kgcm2
    q[Q.JUMP_RAD] = jump_rad
    q[Q.PRATE_MAX] = pressure_rate_max
    q[Q.PRATE_TAU_S] = 0.005
    q[Q.P_MIN] = -0.5
    q[Q.P_MAX] = p.p0 + p.dp_max + 1.5
    q[Q.DP_MAX] = p.dp_max + 0.5
    return q


def new_supervisor() -> npt.NDArray[np.float64]:
    return np.zeros(N_SUP)


@jit
def supervise(
    u: npt.NDArray[np.float64],
    q: npt.NDArray[np.float64],
    cs: npt.NDArray[np.float64],
    y: npt.NDArray[np.float64],
    status: int,
    t: float,
    dt: float,
) -> None:
    """Check one tick's readings (y, fresh only when status is OK) and trip on a fault."""
    angle = y[Y.ANGLE]
    p1 = y[Y.P1]
    p2 = y[Y.P2]
    seen = u[U.SEEN] != 0.0
    enc_last = u[U.ENC_LAST]
    p1_prev = u[U.P1_PREV]
    p2_prev = u[U.P2_PREV]
    angle_prev = u[U.ANGLE_PREV]
    code = 0
    if status == Status.ERROR:
        code = Fault.DRIVER
    elif status == Status.NO_DATA:
        u[U.NODATA_S] += dt
        if u[U.NODATA_S] > q[Q.TIMEOUT_S]:
            code = Fault.SENSOR_TIMEOUT
    else:
        gap = u[U.NODATA_S] + dt
        u[U.NODATA_S] = 0.0
        dp_meas = 0.5 * (p2 - p1)
        finite = math.isfinite(angle) and math.isfinite(p1) and math.isfinite(p2)
        if finite and seen:
            # Pressure rate, filtered over a few ms so sensor noise does not trip it.
            a = dt / (q[Q.PRATE_TAU_S] + dt)
            u[U.P1_RATE] += a * ((p1 - p1_prev) / gap - u[U.P1_RATE])
            u[U.P2_RATE] += a * ((p2 - p2_prev) / gap - u[U.P2_RATE])
            # The joint cannot move further than jump_rad per tick (≈ 100 rad/s).
            if abs(angle - angle_prev) > q[Q.JUMP_RAD] * gap / dt:
                code = Fault.ENCODER_JUMP
            if angle != enc_last:
                u[U.ENC_LAST] = angle
                u[U.ENC_T] = 0.0
                u[U.DP_AT_ENC] = dp_meas
            else:
                u[U.ENC_T] += gap
                moved = abs(dp_meas - u[U.DP_AT_ENC]) > q[Q.FREEZE_DP]
                if q[Q.CLAMPED] == 0.0 and u[U.ENC_T] > q[Q.FREEZE_S] and moved:
                    code = Fault.FROZEN_ENCODER
            if max(abs(u[U.P1_RATE]), abs(u[U.P2_RATE])) > q[Q.PRATE_MAX]:
                code = Fault.PRESSURE_RATE
            if min(p1, p2) < q[Q.P_MIN] or max(p1, p2) > q[Q.P_MAX] or abs(dp_meas) > q[Q.DP_MAX]:
                code = Fault.PRESSURE_RANGE
        elif finite:
            u[U.SEEN] = 1.0
            u[U.ENC_LAST] = angle
            u[U.DP_AT_ENC] = dp_meas
        if finite:
            u[U.P1_PREV] = p1
            u[U.P2_PREV] = p2
            u[U.ANGLE_PREV] = angle
    if code != 0:
        trip(cs, code, t)


def reset_supervisor(u: npt.NDArray[np.float64]) -> None:
    """Forget history after a reset (the next frame starts the checks afresh)."""
    u[:] = 0.0
