"""Controller-side linear models of the joint (paper section 3) and their step-response figures.

The pressure control unit (eq. 4) and the joint's second-order form (eqs. 6–8) as python-control
transfer functions, the Fig. 9 step response, and the inflection-tangent identification of
latency T_L and adjustment time T_A (section 3.3) that the CHR tuning rule needs.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict

from drivers.params import JointParams

if TYPE_CHECKING:  # python-control (and the matplotlib it imports) loads on first use: 2.5 s off every server start
    import control as ct

Controllability = Literal["easy", "controllable", "controllable, high effort", "hardly controllable"]
"""Classes of the T_L/T_A ratio (section 3.3, after the paper's reference [14])."""

_FROZEN = ConfigDict(frozen=True, extra="forbid")


class StepResponse(BaseModel):
    """Angle response of eq. 8 to a Δp step, as in the paper's Fig. 9."""

    model_config = _FROZEN

    dp_kgcm2: float
    final_angle_rad: float
    time_s: list[float]
    angle_rad: list[float]


class InflectionTangent(BaseModel):
    """The tangent at a step response's inflection point and the T_L, T_A it defines (section 3.3)."""

    model_config = _FROZEN

    T_L_s: float
    T_A_s: float
    t_inflection_s: float
    y_inflection: float
    slope_per_s: float


class Identification(BaseModel):
    """Second-order parameters of eq. 7 and the step-response figures of section 3.3."""

    model_config = _FROZEN

    T_J_s: float
    zeta: float
    K_J: float
    T_L_s: float
    T_A_s: float
    TL_over_TA: float
    controllability: Controllability


def pcu_tf(p: JointParams) -> ct.TransferFunction:
    """Pressure control unit, eq. 4: K_C / (1 + T_C s), commanded to actual Δp (kg/cm²)."""
    import control as ct

    return ct.tf([p.K_C], [p.T_C, 1.0], inputs="u", outputs="dp", name="pcu")


def joint_tf(p: JointParams) -> ct.TransferFunction:
    """Joint, eq. 8: K_J / (1 + 2ζ T_J s + T_J² s²), from Δp (kg/cm²) to φ (rad).

    ζ is the physical, positive damping (NOTES item 1); this equals B r / (J s² + D s − A r²).
    """
    import control as ct

    T_J = p.T_J_s
    return ct.tf([p.K_J], [T_J**2, 2.0 * p.zeta * T_J, 1.0], inputs="dp", outputs="phi", name="joint")


def _step_arrays(
    p: JointParams, dp_kgcm2: float, t_end_s: float, n: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Times and angles of eq. 8's response to a Δp step of dp_kgcm2."""
    import control as ct

    if t_end_s <= 0.0 or n < 3:
        raise ValueError("need t_end_s > 0 and n >= 3")
    t = np.linspace(0.0, t_end_s, n)
    response = ct.step_response(joint_tf(p) * dp_kgcm2, T=t)
    return np.asarray(response.time, dtype=float), np.asarray(response.outputs, dtype=float).reshape(-1)


def joint_step_response(p: JointParams, dp_kgcm2: float = 2.0, t_end_s: float = 0.3, n: int = 3001) -> StepResponse:
    """Step response of eq. 8 to a Δp step (the paper's Fig. 9 uses 2 kg/cm²)."""
    t, y = _step_arrays(p, dp_kgcm2, t_end_s, n)
    return StepResponse(dp_kgcm2=dp_kgcm2, final_angle_rad=p.K_J * dp_kgcm2, time_s=t.tolist(), angle_rad=y.tolist())


def inflection_tangent(t: npt.ArrayLike, y: npt.ArrayLike, y_final: float) -> InflectionTangent:
    """Latency T_L and adjustment time T_A from the tangent at the inflection point (section 3.3).

    The inflection point is the extremum of dy/dt, located to sub-sample accuracy by a parabola
    through the three samples around it. T_L is where the tangent crosses y = 0, T_A the time from
    there until the tangent reaches y_final.
    """
    t_arr = np.asarray(t, dtype=float)
    y_arr = np.asarray(y, dtype=float)
    if t_arr.shape != y_arr.shape or t_arr.ndim != 1 or t_arr.size < 3:
        raise ValueError("t and y must be 1-D arrays of the same length (at least 3)")
    if y_final == 0.0:
        raise ValueError("y_final must be non-zero")
    direction = math.copysign(1.0, y_final)
    dy = np.gradient(y_arr, t_arr)
    k = int(np.argmax(direction * dy))
    if k == 0 or k == t_arr.size - 1:
        raise ValueError("the steepest slope is at the edge of the record: no interior inflection point")
    window = slice(k - 1, k + 2)
    t_k = t_arr[k]
    tw = t_arr[window] - t_k  # centred abscissa keeps the 3-point fits well conditioned
    dy_fit = np.polyfit(tw, dy[window], 2)
    offset = -dy_fit[1] / (2.0 * dy_fit[0]) if dy_fit[0] != 0.0 else 0.0
    offset = float(np.clip(offset, tw[0], tw[-1]))
    slope = float(np.polyval(dy_fit, offset))
    y_i = float(np.polyval(np.polyfit(tw, y_arr[window], 2), offset))
    t_i = float(t_k + offset)
    if slope * direction <= 0.0:
        raise ValueError("the response never moves towards y_final")
    T_L = t_i - y_i / slope
    T_A = y_final / slope
    return InflectionTangent(T_L_s=T_L, T_A_s=T_A, t_inflection_s=t_i, y_inflection=y_i, slope_per_s=slope)


def controllability_class(ratio: float) -> Controllability:
    """Class of a T_L/T_A ratio: < 0.1 easy, < 0.3 controllable, ≤ 0.8 high effort, else hardly.

    Section 3.3 quotes 0–0.1 as easy, over 0.8 as hardly controllable, 0.36 as high effort.
    """
    if not math.isfinite(ratio) or ratio < 0.0:
        raise ValueError(f"T_L/T_A must be a finite non-negative number, got {ratio!r}")
    if ratio < 0.1:
        return "easy"
    if ratio < 0.3:
        return "controllable"
    if ratio <= 0.8:
        return "controllable, high effort"
    return "hardly controllable"


def identify(p: JointParams, dp_kgcm2: float = 2.0) -> Identification:
    """T_J, ζ, K_J (eq. 7) and T_L, T_A, T_L/T_A from the simulated step response (section 3.3)."""
    # Eq. 8's inflection point lies at t ≤ (π/2) T_J for every ζ ≥ 0 (the undamped case is the
    # latest), so a 4 T_J record holds it; the final value K_J·Δp is exact. 401 samples keep the
    # call near 3 ms with T_L, T_A within 1e-4 of a 20001-sample record.
    t, y = _step_arrays(p, dp_kgcm2, 4.0 * p.T_J_s, 401)
    tangent = inflection_tangent(t, y, p.K_J * dp_kgcm2)
    ratio = tangent.T_L_s / tangent.T_A_s
    return Identification(
        T_J_s=p.T_J_s,
        zeta=p.zeta,
        K_J=p.K_J,
        T_L_s=tangent.T_L_s,
        T_A_s=tangent.T_A_s,
        TL_over_TA=ratio,
        controllability=controllability_class(ratio),
    )
