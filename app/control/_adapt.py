"""The adaptive PI-MBPI's online estimate of the actuator: RLS with forgetting on eq. 3, 5.

What the PI-MBPI's model gets wrong and costs it (measured, `softarm bench adaptive`) is the
ratio of the muscles' stiffness to their pressure gain, A r² to B r: at rest eq. 3 balances
A r² φ = −B r Δp, so a wrong ratio turns the torque estimate into a spurious torque
proportional to the angle (A × 0.8, B × 1.2: a third of A r² φ, 1.1 N·m at 0.4 rad), which the
outer integrator must work off, overshooting 29 %. A wrong scale (A and B off together) or a
wrong J is a loop-gain error the cascade tolerates. So the estimate is θ_A, A r² over the
model's, with B r, J, C and D the model's; and the tube's friction F_c (its Dahl friction, about
F_c sign φ̇ while sliding), which is left out of the torque but has to be estimated: unmodelled,
its ±0.15 N·m biases θ_A. The scale is not estimated because, from the encoder and the
pressures, it is not identifiable at the paper's speeds: scaling A, B, C, D and J together
changes no signal, and what fixes the scale, J φ̈, is about 1 % of A r² φ in the sine (b), below
what eq. 3 gets wrong of the muscles' nonlinearity (an estimator of A, B and J together slid
onto its bounds on the paper's own rig).

Both sides of eq. 3 pass the same filter H = ω²/(s + ω)² (a state-variable filter: H φ, s H φ
and s² H φ come from its two states, so no measured signal is differentiated):

    J₀ s² H φ + D₀ s H φ + C₀ H φ̇³ − (B r)₀ H Δp = θ_A (A r²)₀ H φ − F_c H sign φ̇

or, on a rig with force sensors and `adapt_sensors` 1, with the measured net torque (F₂ − F₁) r
through H in place of J₀ s² H φ: then no J is assumed (the load's inertia biases nothing).

with Δp measured ((p₂ − p₁)/2). Recursive least squares with exponential forgetting (memory
`forget_s`) tracks θ as the muscles drift. Guards, because the estimate feeds the loop: it
updates only while the joint moves (|s H φ| above MIN_SPEED; at rest the equation says little,
and forgetting would wind the covariance up), the covariance is bounded, θ_A stays within
±`adapt_spread` of the model and F_c within FRICTION_RANGE_NM, and a non-finite value restarts the
estimate at the model. Compiled like the laws: the live loop and the headless runner run this.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from app.control.layout import C, G, M, Y
from drivers.jit import jit

Vec = npt.NDArray[np.float64]

MIN_SPEED_RAD_S = 0.05
"""Below this filtered speed the estimator holds (no update, no forgetting): the joint at rest."""
P0 = 1.0
"""The covariance the estimate starts with (normalised units: θ's plausible spread is ±1)."""
P_MAX = 10.0
"""A bound on the covariance's trace: forgetting stops winding it up past this."""
FRICTION_RANGE_NM = (0.0, 2.0)
"""F_c's admissible range, N·m (the paper's tube: about 0.15)."""
SIGN_WIDTH_RAD_S = 0.02
"""The friction regressor's sign φ̇, smoothed over this speed (the encoder's noise at rest)."""


@jit
def estimator_reset(cs: Vec, y: Vec) -> None:
    """Start at the model (θ_A = 1, no friction) with the initial covariance; the filters at the
    current sample."""
    cs[C.TH_A] = 1.0
    cs[C.TH_F] = 0.0
    cs[C.P_AA] = P0
    cs[C.P_AF] = 0.0
    cs[C.P_FF] = P0
    angle = y[Y.ANGLE]
    dp_meas = cs[C.DP_MEAS]
    vel = cs[C.VEL]
    cs[C.F_PHI] = angle if math.isfinite(angle) else 0.0
    cs[C.F_PHI_D] = 0.0
    cs[C.F_DP] = dp_meas if math.isfinite(dp_meas) else 0.0
    cs[C.F_DP_D] = 0.0
    cs[C.F_V3] = vel * vel * vel if math.isfinite(vel) else 0.0
    cs[C.F_V3_D] = 0.0
    cs[C.F_SGN] = math.tanh(vel / SIGN_WIDTH_RAD_S) if math.isfinite(vel) else 0.0
    cs[C.F_SGN_D] = 0.0
    tq = y[Y.TORQUE]
    cs[C.F_TQ] = tq if math.isfinite(tq) else 0.0
    cs[C.F_TQ_D] = 0.0
    cs[C.ADAPT_N] = 0.0


@jit
def _bounded(th_a: float, th_f: float, spread: float) -> tuple[float, float]:
    """(θ_A, F_c) projected into their admissible box."""
    return min(max(th_a, 1.0 - spread), 1.0 + spread), min(max(th_f, FRICTION_RANGE_NM[0]), FRICTION_RANGE_NM[1])


@jit
def estimator_bound(cs: Vec, g: Vec) -> None:
    """The estimate into its admissible range (a retune may have narrowed it): the loop never runs
    on an estimate outside the range its gains were judged over."""
    cs[C.TH_A], cs[C.TH_F] = _bounded(cs[C.TH_A], cs[C.TH_F], g[G.ADAPT_SPREAD])


@jit
def _filter(x: float, xd: float, u: float, w: float, dt: float) -> tuple[float, float, float]:
    """One step of H = ω²/(s + ω)² driven by u: (H u, s H u, s² H u), semi-implicit Euler."""
    xdd = w * w * (u - x) - 2.0 * w * xd
    xd_new = xd + dt * xdd
    return x + dt * xd_new, xd_new, xdd


@jit
def _rls_update(cs: Vec, x_a: float, x_f: float, target: float, lam: float, spread: float) -> bool:
    """One RLS step on the regressor (x_a, x_f) toward target, forgetting λ, θ projected into its
    box; False if anything came out non-finite (the caller restarts at the model)."""
    th_a, th_f = cs[C.TH_A], cs[C.TH_F]
    p_aa, p_af, p_ff = cs[C.P_AA], cs[C.P_AF], cs[C.P_FF]
    err = target - (th_a * x_a + th_f * x_f)
    px_a = p_aa * x_a + p_af * x_f  # P x (P symmetric)
    px_f = p_af * x_a + p_ff * x_f
    denom = lam + x_a * px_a + x_f * px_f
    if not (math.isfinite(denom) and denom > 0.0):
        return False
    th_a, th_f = _bounded(th_a + px_a / denom * err, th_f + px_f / denom * err, spread)
    inv = 1.0 / lam  # P ← (P − P x xᵀ P / denom) / λ
    p_aa = (p_aa - px_a * px_a / denom) * inv
    p_af = (p_af - px_a * px_f / denom) * inv
    p_ff = (p_ff - px_f * px_f / denom) * inv
    ok = math.isfinite(th_a) and math.isfinite(th_f) and math.isfinite(p_af) and p_aa > 0.0 and p_ff > 0.0
    ok = ok and math.isfinite(p_aa) and math.isfinite(p_ff)
    cs[C.TH_A], cs[C.TH_F] = th_a, th_f
    cs[C.P_AA], cs[C.P_AF], cs[C.P_FF] = p_aa, p_af, p_ff
    return ok


@jit
def estimator_step(cs: Vec, g: Vec, m: Vec, y: Vec, dt: float) -> None:
    """One tick of the estimate from the encoder, the observer's velocity and the measured Δp."""
    angle = y[Y.ANGLE]
    dp_meas = cs[C.DP_MEAS]
    vel = cs[C.VEL]
    r = m[M.R]
    a0, b0, c0, d0, j0 = m[M.A] * r * r, m[M.B] * r, m[M.C], m[M.D], m[M.J]
    w = 2.0 * math.pi * g[G.ADAPT_HZ]
    spread = g[G.ADAPT_SPREAD]
    forget_s = g[G.FORGET_S]
    phi_x, phi_xd = cs[C.F_PHI], cs[C.F_PHI_D]
    dp_x, dp_xd = cs[C.F_DP], cs[C.F_DP_D]
    v3_x, v3_xd = cs[C.F_V3], cs[C.F_V3_D]
    sg_x, sg_xd = cs[C.F_SGN], cs[C.F_SGN_D]
    tq_x, tq_xd = cs[C.F_TQ], cs[C.F_TQ_D]
    tau_meas = y[Y.TORQUE]
    sensors = g[G.ADAPT_SENSORS] != 0.0
    trace = cs[C.P_AA] + cs[C.P_FF]
    if not (math.isfinite(angle) and math.isfinite(dp_meas) and math.isfinite(vel)):
        return  # a sensor fault: the supervisor trips, the estimate holds
    if sensors and not math.isfinite(tau_meas):
        return  # no torque measured (a rig without force sensors): the estimate holds
    f_phi, f_phi_d, f_phi_dd = _filter(phi_x, phi_xd, angle, w, dt)
    f_dp, f_dp_d, _ = _filter(dp_x, dp_xd, dp_meas, w, dt)
    f_v3, f_v3_d, _ = _filter(v3_x, v3_xd, vel * vel * vel, w, dt)
    f_sg, f_sg_d, _ = _filter(sg_x, sg_xd, math.tanh(vel / SIGN_WIDTH_RAD_S), w, dt)
    cs[C.F_PHI] = f_phi
    cs[C.F_PHI_D] = f_phi_d
    cs[C.F_DP] = f_dp
    cs[C.F_DP_D] = f_dp_d
    cs[C.F_V3] = f_v3
    cs[C.F_V3_D] = f_v3_d
    cs[C.F_SGN] = f_sg
    cs[C.F_SGN_D] = f_sg_d
    if sensors:
        f_tq, f_tq_d, _ = _filter(tq_x, tq_xd, tau_meas, w, dt)
        cs[C.F_TQ] = f_tq
        cs[C.F_TQ_D] = f_tq_d
    else:
        f_tq = 0.0
    if abs(f_phi_d) < MIN_SPEED_RAD_S:
        return  # no excitation: hold the estimate and its covariance
    # the regressors (A r² scaled by the model's; the friction's sign) and the target, the torque
    # eq. 3 leaves for them. The joint's net torque: measured (F₂ − F₁) r where asked (no J needed), else J₀ φ̈
    net = f_tq if sensors else j0 * f_phi_dd
    target = net + d0 * f_phi_d + c0 * f_v3 - b0 * f_dp
    lam = 1.0 if trace > P_MAX else math.exp(-dt / forget_s)  # bounded covariance: stop forgetting
    if not _rls_update(cs, a0 * f_phi, -f_sg, target, lam, spread):
        estimator_reset(cs, y)  # back to the model in force
        return
    cs[C.ADAPT_N] += 1.0
