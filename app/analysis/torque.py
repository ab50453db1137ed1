"""The inner torque loop alone (torque mode, and the torque-step experiment of Fig. 17).

With the joint clamped, the loop is the torque PI (eq. 10) driving the PCU (eq. 4), whose Δp makes
the torque B r Δp (eq. 3), fed back: τ_ref → τ. Its poles are the torque law's verdict; its step
response gives the report's linear T_T. (Imported by name, not from app.analysis: it uses
app.experiments.metrics, which uses app.analysis.)
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from pydantic import BaseModel, ConfigDict

from app.analysis.linear import pcu_tf
from app.analysis.stability import ComplexPair, damping_min, pid_tf, sorted_pairs
from app.experiments.metrics import REACHED_FRACTION, TIME_CONSTANT_FRACTION, reach_times_s
from drivers.params import JointParams

if TYPE_CHECKING:  # python-control (and the matplotlib it imports) loads on first use: 2.5 s off every server start
    import control as ct

_FROZEN = ConfigDict(frozen=True, extra="forbid")


class TorqueStability(BaseModel):
    """Closed-loop poles of the clamped torque loop."""

    model_config = _FROZEN

    poles: list[ComplexPair]
    damping_min: float
    stable: bool


class InnerLoopLinear(BaseModel):
    """The clamped torque loop's step response: 63.2 % time (T_T), 90 % time, overshoot."""

    model_config = _FROZEN

    T_T_s: float
    t90_s: float
    overshoot_pct: float


def torque_loop(p: JointParams, Kp_tau: float, Ki_tau: float) -> ct.TransferFunction:
    """The closed torque loop τ_ref → τ with the joint clamped: PI → PCU → B r, τ fed back."""
    import control as ct

    return ct.feedback(pid_tf(Kp_tau, Ki_tau, 0.0) * pcu_tf(p) * p.torque_gain_nm_per_kgcm2, 1)


def torque_stability(p: JointParams, Kp_tau: float, Ki_tau: float) -> TorqueStability:
    """The clamped torque loop's poles and least damping ratio (continuous, no sample delay)."""
    poles = np.asarray(torque_loop(p, Kp_tau, Ki_tau).poles(), dtype=complex)
    return TorqueStability(poles=sorted_pairs(poles), damping_min=damping_min(poles),
                           stable=bool(np.all(poles.real < 0.0)))  # fmt: skip


def inner_loop_linear(p: JointParams, Kp_tau: float, Ki_tau: float) -> InnerLoopLinear:
    """Step response of the linear clamped torque loop (no saturation): 63.2 % and 90 % times, overshoot."""
    import control as ct

    t = np.linspace(0.0, 1.0, 20001)
    y = np.asarray(ct.step_response(torque_loop(p, Kp_tau, Ki_tau), T=t).outputs, dtype=float).reshape(-1)
    ones = np.ones_like(t)
    (T_T,) = reach_times_s(t, y, ones, (0.0,), TIME_CONSTANT_FRACTION)
    (t90,) = reach_times_s(t, y, ones, (0.0,), REACHED_FRACTION)
    if T_T is None or t90 is None:
        raise ValueError(f"the linear inner loop with K_P,T {Kp_tau}, K_I,T {Ki_tau} does not reach its step in 1 s")
    return InnerLoopLinear(T_T_s=T_T, t90_s=t90, overshoot_pct=max(0.0, 100.0 * (float(y.max()) - 1.0)))
