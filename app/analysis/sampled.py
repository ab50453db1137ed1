"""The loops as the controller runs them: sampled at the tick, the cascade's outer loop held for
`ratio` ticks, the velocity from the observer (time constant Tv).

The continuous analysis (stability.py, torque.py) idealises all three: Table 1's cascade runs
both loops continuously on the true velocity, and eq. 9's PID and the torque loop have no sample
delay. A loop it calls stable can be unstable as run: an inner integral gain too high for a
2 kHz tick, an outer loop slowed to 20 Hz (ratio 100), a velocity observer too slow behind the
rate term Kd_pos, or one faster than the tick can integrate. So here the plant of eqs. 3–5 (the
PCU lag and the damped joint; the joint clamped for the torque loop alone, as in Fig. 17) is
discretised exactly for a command held over one tick, and the controller is the compiled laws'
arithmetic (app.control.compiled), tick by tick, with the reference at rest: the observer, the PID's
filtered derivative on the measurement, the outer PI with its rate term on every ratio-th tick,
the inner PI on the model's torque or the sensors'. That is linear while no limit is reached.
The loop is stable iff its map over one period (one tick, or `ratio` ticks for a cascade) has
every eigenvalue inside the unit circle (by a margin: MIN_DECAY_PER_S).

An integrator whose gain is 0 (below GAIN_RESOLUTION) is left out (its state never changes: no loop, as pid_tf adds no
pole for an absent term), and so is the observer where the law never reads it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.linalg
from pydantic import BaseModel, ConfigDict

from app.analysis.stability import GAIN_RESOLUTION
from app.channels import TICK_HZ
from app.control.laws import LAWS
from app.control.layout import Law
from drivers.params import JointParams

Matrix = npt.NDArray[np.float64]
GainMap = Mapping[str, float | int | str]

SAMPLED_LAWS = tuple(law for law, s in LAWS.items() if s.analysis is not None)
"""The laws with a linear loop (the relay is a relay; off runs no loop): a view of LAWS."""

_CASCADES = tuple(law for law, s in LAWS.items() if s.cascade)

MIN_DECAY_PER_S = 1e-3
"""A mode that decays slower than this (a time constant over 1000 s) counts as not decaying: a
marginal loop (a free joint under a torque loop, say) lands either side of |λ| = 1 numerically."""


class SampledStability(BaseModel):
    """The loop as run: the largest |eigenvalue| of its map over one period; < 1 is stable."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    period_s: float
    spectral_radius: float
    stable: bool


@dataclass(frozen=True)
class SampledLoop:
    """A loop's per-tick maps: `outer` for a tick on which the outer loop runs (every tick of a
    single loop), `inner` for the others; the state is named by `states`."""

    states: tuple[str, ...]
    outer: Matrix
    inner: Matrix
    ratio: int
    dt_s: float

    def period_map(self) -> Matrix:
        """The map over one period: an outer tick, then ratio − 1 inner ones."""
        return np.linalg.matrix_power(self.inner, self.ratio - 1) @ self.outer


def _plant(p: JointParams, clamped: bool, dt_s: float) -> tuple[Matrix, Matrix]:
    """(Ad, Bd) of the plant for a command held over dt_s; the state is (Δp, φ, φ̇), or Δp when clamped.

    Δp' = (K_C u − Δp)/T_C (eq. 4); J φ̈ = A r² φ + B r Δp − D φ̇ (eqs. 3, 5, linear part).
    """
    if clamped:
        a = np.array([[-1.0 / p.T_C]])
    else:
        ar2, br = p.stiffness_nm_per_rad, p.torque_gain_nm_per_kgcm2
        a = np.array([[-1.0 / p.T_C, 0.0, 0.0], [0.0, 0.0, 1.0], [br / p.J, ar2 / p.J, -p.D / p.J]])
    n = a.shape[0]
    augmented = np.zeros((n + 1, n + 1))
    augmented[:n, :n] = a
    augmented[0, n] = p.K_C / p.T_C
    e = scipy.linalg.expm(augmented * dt_s)
    return e[:n, :n], e[:n, n]


def _present(gain: float | int | str) -> bool:
    """Whether an integral gain makes an integrator (as pid_tf: below GAIN_RESOLUTION it is absent)."""
    return abs(float(gain)) >= GAIN_RESOLUTION


def _states(law: Law, g: GainMap) -> tuple[str, ...]:
    """The loop's state: the plant's, then the controller's that take part."""
    clamped = law == Law.TORQUE
    names = ["dp"] if clamped else ["dp", "phi", "omega"]
    reads_velocity = law in _CASCADES or (law == Law.TORQUE and g["feedback"] != "sensors")
    if reads_velocity:
        names += ["vel", "angle_hat"]
    if law == Law.PID:
        names += ["angle_prev", "dterm"] + (["i_pid"] if _present(g["Ki"]) else [])
    if law in _CASCADES:
        names += ["tau_ref"] + (["i_pos"] if _present(g["Ki_pos"]) else [])
    if law in (*_CASCADES, Law.TORQUE) and _present(g["Ki_tau"]):
        names.append("i_tau")
    return tuple(names)


def _tick(law: Law, g: GainMap, p: JointParams, states: tuple[str, ...], dt_s: float,
          a_ratio: float) -> Callable[..., Matrix]:  # fmt: skip
    """One tick of the law on the plant, as a function of the state (linear: read as a matrix).

    a_ratio: the controller's A r² over the plant's (an adaptive law's frozen estimate; 1 for
    every other law, whose model is the plant's).
    """
    ix = {name: i for i, name in enumerate(states)}
    clamped = law == Law.TORQUE
    plant = ("dp",) if clamped else ("dp", "phi", "omega")
    ad, bd = _plant(p, clamped, dt_s)
    ar2, br = p.stiffness_nm_per_rad * a_ratio, p.torque_gain_nm_per_kgcm2
    ratio = int(g["ratio"]) if law in _CASCADES else 1
    sensors = law == Law.PI_PI or (law == Law.TORQUE and g["feedback"] == "sensors")

    def step(z: Matrix, outer: bool) -> Matrix:
        def x(name: str) -> float:
            return float(z[ix[name]]) if name in ix else 0.0

        out = np.zeros(len(states))

        def put(name: str, value: float) -> None:
            if name in ix:
                out[ix[name]] = value

        dp, phi, omega = x("dp"), x("phi"), x("omega")
        vel = 0.0
        if "vel" in ix:  # _measure: the critically damped tracking observer, bandwidth 1/Tv
            w = 1.0 / float(g["Tv"])
            e = phi - x("angle_hat")
            vel = x("vel") + w * w * e * dt_s
            put("vel", vel)
            put("angle_hat", x("angle_hat") + (vel + 2.0 * w * e) * dt_s)
        if law == Law.P_ONLY:
            u = -float(g["Kp"]) * phi
        elif law == Law.PID:  # _pid: derivative on the measurement through its filter
            tf = float(g["Tf"])
            dterm = (tf * x("dterm") - float(g["Kd"]) * (phi - x("angle_prev"))) / (tf + dt_s)
            u = -float(g["Kp"]) * phi + x("i_pid") + dterm
            put("dterm", dterm)
            put("angle_prev", phi)
            put("i_pid", x("i_pid") - float(g["Ki"]) * phi * dt_s)
        else:
            tau_ref = 0.0
            if law in _CASCADES:  # _cascade: the outer PI on every ratio-th tick, held between
                tau_ref, i_pos = x("tau_ref"), x("i_pos")
                if outer:
                    tau_ref = -float(g["Kp_pos"]) * phi + i_pos - float(g["Kd_pos"]) * vel
                    i_pos -= float(g["Ki_pos"]) * phi * dt_s * ratio
                put("tau_ref", tau_ref)
                put("i_pos", i_pos)
            # _inner: the sensors measure the joint's torque; the model (eq. 3) estimates it
            tau_fb = ar2 * phi + br * dp - p.D * (omega if sensors else vel)
            e_tau = tau_ref - tau_fb
            u = float(g["Kp_tau"]) * e_tau + x("i_tau")
            put("i_tau", x("i_tau") + float(g["Ki_tau"]) * e_tau * dt_s)
        xp = ad @ np.array([x(name) for name in plant]) + bd * u
        for name, value in zip(plant, xp, strict=True):
            put(name, float(value))
        return out

    return step


def sampled_loop(law: Law, gains: GainMap, p: JointParams, tick_hz: float = TICK_HZ,
                 a_ratio: float = 1.0) -> SampledLoop:  # fmt: skip
    """The per-tick maps of `law` with `gains` (every key of its gains model) on the joint p (with
    the controller's A r² off by `a_ratio`, as in _tick)."""
    if law not in SAMPLED_LAWS:
        raise ValueError(f"law {law.name.lower()}: no linear loop to analyse")
    dt_s = 1.0 / tick_hz
    states = _states(law, gains)
    step = _tick(law, gains, p, states, dt_s, a_ratio)
    basis = np.eye(len(states))
    outer = np.column_stack([step(basis[:, i], True) for i in range(len(states))])
    inner = np.column_stack([step(basis[:, i], False) for i in range(len(states))])
    ratio = max(int(gains["ratio"]), 1) if law in _CASCADES else 1
    return SampledLoop(states, outer, inner, ratio, dt_s)


def sampled_stability(law: Law, gains: GainMap, p: JointParams, tick_hz: float = TICK_HZ,
                      a_ratio: float = 1.0) -> SampledStability:  # fmt: skip
    """Whether the loop, as the controller runs it at tick_hz, is stable: spectral radius < 1."""
    loop = sampled_loop(law, gains, p, tick_hz, a_ratio)
    period_s = loop.ratio * loop.dt_s
    radius = float(np.max(np.abs(np.linalg.eigvals(loop.period_map()))))
    stable = radius < np.exp(-MIN_DECAY_PER_S * period_s)
    return SampledStability(period_s=period_s, spectral_radius=radius, stable=bool(stable))
