"""The control laws, compiled: PID (eq. 9), the PI-PI / PI-MBPI cascade (and the PI-MBPI on an
estimated model, app.control._adapt), torque, P-only, off.

One implementation each, used unchanged by the headless runner and the real-time loop.
No wall clock inside: every function takes dt. State lives in the caller's vectors
(layouts in app.control.layout), so a tick allocates nothing.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from app.control._adapt import estimator_bound, estimator_reset, estimator_step
from app.control.layout import N_MEAS, N_REF, C, Fault, G, Law, M, R, Y
from drivers.jit import jit

Vec = npt.NDArray[np.float64]
# Performance note: in these compiled functions, array elements are read unconditionally
# (into locals, at the top) and only written inside branches. An array read inside a branch
# keeps numba's reference counting in the loop (atomic operations, ~50 ns per tick).

# Law and Fault members are constants here too; numba cannot make a float of one, so a
# store into a vector takes `.value` (cs[C.LAW] = Law.OFF.value) and a read compares as an int.


@jit
def _clip(u: float, limit: float) -> float:
    return min(max(u, -limit), limit)


@jit
def pi_step(integ: float, e: float, kp: float, ki: float, dt: float, limit: float, extra: float) -> tuple[float, float]:
    """A PI step with output limit and conditional-integration anti-windup.

    u = kp e + integ + extra, limited to ±limit; the integral (kept in output units, so
    a change of ki never bumps the output) stops while the output sits on a limit and
    the error pushes it further.
    """
    u_raw = kp * e + integ + extra
    u = _clip(u_raw, limit)
    if not ((u_raw >= limit and e > 0.0) or (u_raw <= -limit and e < 0.0)):
        integ = _clip(integ + ki * e * dt, limit)
    return u, integ


@jit
def model_torque(m: Vec, angle: float, vel: float, dp: float) -> float:
    """The actuator model of eq. 3, τ = A r² φ + B r Δp − C φ̇³ − D φ̇ (damping opposes motion)."""
    r = m[M.R]
    return actuator_torque(m[M.A] * r * r, m[M.B] * r, m[M.C], m[M.D], angle, vel, dp)


@jit
def actuator_torque(ar2: float, br: float, c: float, d: float, angle: float, vel: float, dp: float) -> float:
    """Eq. 3 with its coefficients given (the model's, or the adaptive law's estimate)."""
    return ar2 * angle + br * dp - c * vel * vel * vel - d * vel


@jit
def feedforward(m: Vec, ref: Vec) -> tuple[float, float]:
    """Model inversion of the reference: the torque J φ̈_ref (eq. 5) and the Δp command for it.

    Eq. 3 solved for Δp gives the pressure the trajectory needs; the PCU lag (eq. 4) is
    inverted with the reference's next derivative, Δp_cmd = Δp + T_C dΔp/dt. Built from
    the reference alone, it leaves the closed loop's poles (the stability analysis) intact.
    """
    r = m[M.R]
    return feedforward_of(m[M.A] * r * r, m[M.B] * r, m[M.J], m[M.C], m[M.D], m[M.TC], ref)


@jit
def feedforward_of(ar2: float, br: float, j: float, c: float, d: float, tc: float, ref: Vec) -> tuple[float, float]:
    """feedforward with the model's coefficients given (the model's, or the adaptive law's)."""
    phi = ref[R.ANGLE]
    vel = ref[R.VEL]
    acc = ref[R.ACC]
    jerk = ref[R.JERK]
    tau = j * acc
    dp = (tau + c * vel * vel * vel + d * vel - ar2 * phi) / br
    ddp = (j * jerk + 3.0 * c * vel * vel * acc + d * acc - ar2 * vel) / br
    return tau, dp + tc * ddp


@jit
def _pid(cs: Vec, g: Vec, m: Vec, y: Vec, ref: Vec, dt: float) -> float:
    """Eq. 9 with the derivative on the measurement through a first-order filter."""
    angle = y[Y.ANGLE]
    e = ref[R.ANGLE] - angle
    tf = g[G.TF]
    cs[C.DTERM] = (tf * cs[C.DTERM] - g[G.KD] * (angle - cs[C.ANGLE_PREV])) / (tf + dt)
    u, cs[C.I_PID] = pi_step(cs[C.I_PID], e, g[G.KP], g[G.KI], dt, m[M.DPMAX], cs[C.DTERM])
    return u


@jit
def _inner(cs: Vec, g: Vec, m: Vec, tau_fb: float, dp_ff: float, dt: float) -> float:
    """The inner PI torque loop (eq. 10) around the held torque reference."""
    cs[C.TAU_FB] = tau_fb
    e = cs[C.TAU_REF] - tau_fb
    u, cs[C.I_TAU] = pi_step(cs[C.I_TAU], e, g[G.KP_TAU], g[G.KI_TAU], dt, m[M.DPMAX], dp_ff)
    return u


@jit
def _outer_extra(cs: Vec, g: Vec, ref: Vec, tau_ff: float) -> float:
    """The outer loop's terms besides its PI: torque feedforward and velocity feedback."""
    return g[G.FF] * tau_ff - g[G.KD_POS] * (cs[C.VEL] - ref[R.VEL])


@jit
def _cascade(cs: Vec, g: Vec, m: Vec, y: Vec, ref: Vec, dt: float, tau_fb: float, tau_ff: float,
             dp_ff: float) -> float:  # fmt: skip
    """The cascade: outer PI position → torque every `ratio` ticks, inner PI torque → Δp, on the
    torque fed back (measured, the model's or the estimate's) and the feedforward given."""
    ratio = max(int(g[G.RATIO]), 1)
    e = ref[R.ANGLE] - y[Y.ANGLE]
    extra = _outer_extra(cs, g, ref, tau_ff)
    i_pos = cs[C.I_POS]
    kp, ki, limit = g[G.KP_POS], g[G.KI_POS], g[G.TAU_LIMIT]
    ff = g[G.FF]
    if int(cs[C.TICK]) % ratio == 0:
        cs[C.TAU_REF], cs[C.I_POS] = pi_step(i_pos, e, kp, ki, dt * ratio, limit, extra)
    return _inner(cs, g, m, tau_fb, ff * dp_ff, dt)


@jit
def _fixed_cascade(cs: Vec, g: Vec, m: Vec, y: Vec, ref: Vec, dt: float, law: int) -> float:
    """PI-PI (the force sensors' torque) or PI-MBPI (the model's, eq. 3), the model's feedforward."""
    tau_ff, dp_ff = feedforward(m, ref)
    tau_meas = y[Y.TORQUE]
    tau_est = cs[C.TAU_EST]
    return _cascade(cs, g, m, y, ref, dt, tau_meas if law == Law.PI_PI else tau_est, tau_ff, dp_ff)


@jit
def estimated_model(cs: Vec, m: Vec, adaptive: bool) -> tuple[float, float, float, float]:
    """The actuator (A r², B r, C, D) a law runs on: the model's, with A r² estimated under the
    adaptive law (app.control._adapt)."""
    r = m[M.R]
    th_a = cs[C.TH_A]
    return (th_a if adaptive else 1.0) * m[M.A] * r * r, m[M.B] * r, m[M.C], m[M.D]


@jit
def _adaptive_cascade(cs: Vec, g: Vec, m: Vec, y: Vec, ref: Vec, dt: float) -> float:
    """PI-MBPI on the estimate: eq. 3's torque and the feedforward with A r² estimated."""
    estimator_step(cs, g, m, y, dt)
    ar2, br, c, d = estimated_model(cs, m, True)
    tau = actuator_torque(ar2, br, c, d, y[Y.ANGLE], cs[C.VEL], cs[C.DP_MEAS])
    if math.isfinite(tau):
        cs[C.TAU_EST] = tau
    tau_ff, dp_ff = feedforward_of(ar2, br, m[M.J], c, d, m[M.TC], ref)
    return _cascade(cs, g, m, y, ref, dt, cs[C.TAU_EST], tau_ff, dp_ff)


@jit
def _torque(cs: Vec, g: Vec, m: Vec, y: Vec, ref: Vec, dt: float) -> float:
    """Torque mode: the inner loop alone tracking the torque reference.

    It feeds back the model torque (eq. 3; ISAC has no force sensors) or, with the
    sensors flag (PI-PI's inner loop), the force sensors' torque.
    """
    tau_ref = ref[R.TORQUE]
    limit = g[G.TAU_LIMIT]
    tau_meas = y[Y.TORQUE]
    tau_est = cs[C.TAU_EST]
    sensors = g[G.TAU_SENSORS] != 0.0
    cs[C.TAU_REF] = _clip(tau_ref, limit)
    return _inner(cs, g, m, tau_meas if sensors else tau_est, 0.0, dt)


@jit
def _relay(cs: Vec, g: Vec, m: Vec, y: Vec, ref: Vec) -> float:
    """Åström–Hägglund relay: Δp = Δp_static ± d on the sign of the error, with hysteresis.

    The joint settles into a limit cycle whose amplitude a and period give the ultimate gain
    K_u = 4d / (π √(a² − ε²)) and period T_u (the describing function of a relay with
    hysteresis ε) without ever running the loop at the edge of stability. Δp_static holds
    the reference against the muscles' stiffness (eq. 3 at rest).
    """
    e = ref[R.ANGLE] - y[Y.ANGLE]
    hyst = g[G.RELAY_H]
    side = cs[C.RELAY]
    if e > hyst:
        side = 1.0
    elif e < -hyst:
        side = -1.0
    elif side == 0.0:
        side = 1.0
    cs[C.RELAY] = side
    _, dp_static = feedforward(m, ref)
    return dp_static + side * g[G.RELAY_DP]


@jit
def _off(cs: Vec, m: Vec, dt: float) -> float:
    """Safe state: ramp Δp to 0 at the model's off rate (no step on the valves)."""
    dp = cs[C.DP]
    if not math.isfinite(dp):
        dp = 0.0
    return dp - _clip(dp, m[M.OFF_RATE] * dt)


@jit
def _check(cs: Vec, m: Vec, y: Vec, ref: Vec, t: float) -> None:
    """Latch a fault when a sensor or the reference is not finite or the joint nears its limit."""
    angle = y[Y.ANGLE]
    phimax = m[M.PHIMAX]
    sensors_ok = True
    for i in range(N_MEAS):
        sensors_ok &= math.isfinite(y[i])
    ref_ok = True
    for i in range(N_REF):
        ref_ok &= math.isfinite(ref[i])
    code = 0
    if not sensors_ok:
        code = Fault.SENSOR_NAN
    elif abs(angle) > phimax:
        code = Fault.ANGLE_LIMIT
    elif not ref_ok:
        code = Fault.BAD_REFERENCE
    if code != 0:
        trip(cs, code, t)


@jit
def trip(cs: Vec, code: int, t: float) -> None:
    """Go to the safe state and latch the cause; only reset_fault clears it."""
    if cs[C.FAULT] == 0.0:
        cs[C.FAULT] = code
        cs[C.FAULT_T] = t
    cs[C.LAW] = Law.OFF.value


@jit
def _measure(cs: Vec, g: Vec, m: Vec, y: Vec, dt: float) -> None:
    """Velocity from the encoder, Δp from the pressures, and the model torque (eq. 3).

    The velocity comes from a critically damped tracking observer on the encoder angle
    (bandwidth 1/Tv): a second-order roll-off of the derivative, so the 8000-step
    quantization barely shows, at a lag of about 2 Tv.
    """
    angle = y[Y.ANGLE]
    dp_meas = 0.5 * (y[Y.P2] - y[Y.P1])
    w = 1.0 / g[G.TV]
    vel = cs[C.VEL]
    angle_hat = cs[C.ANGLE_HAT]
    seen = math.isfinite(cs[C.ANGLE_PREV])
    if math.isfinite(angle):
        if seen:
            e = angle - angle_hat
            vel += w * w * e * dt
            cs[C.VEL] = vel
            cs[C.ANGLE_HAT] = angle_hat + (vel + 2.0 * w * e) * dt
        else:
            cs[C.ANGLE_HAT] = angle
            cs[C.ANGLE_PREV] = angle
    if math.isfinite(dp_meas):
        cs[C.DP_MEAS] = dp_meas
    tau = model_torque(m, angle, cs[C.VEL], cs[C.DP_MEAS])
    if math.isfinite(tau):
        cs[C.TAU_EST] = tau


@jit
def tick(cs: Vec, g: Vec, m: Vec, y: Vec, ref: Vec, t: float, dt: float) -> float:
    """One 2 kHz control tick: check, measure, run the active law, guard the output.

    Returns the Δp command, which is always finite and within ±dp_max whatever the inputs.
    """
    _check(cs, m, y, ref, t)
    _measure(cs, g, m, y, dt)
    angle = y[Y.ANGLE]
    kp = g[G.KP]
    ref_angle = ref[R.ANGLE]
    dpmax = m[M.DPMAX]
    law = int(cs[C.LAW])
    if law == Law.PID:
        u = _pid(cs, g, m, y, ref, dt)
    elif law == Law.PI_PI or law == Law.PI_MBPI:
        u = _fixed_cascade(cs, g, m, y, ref, dt, law)
    elif law == Law.PI_MBPI_ADAPTIVE:
        u = _adaptive_cascade(cs, g, m, y, ref, dt)
    elif law == Law.TORQUE:
        u = _torque(cs, g, m, y, ref, dt)
    elif law == Law.P_ONLY:
        u = kp * (ref_angle - angle)
    elif law == Law.RELAY:
        u = _relay(cs, g, m, y, ref)
    else:
        u = _off(cs, m, dt)
    if not math.isfinite(u):
        trip(cs, Fault.SENSOR_NAN.value, t)
        u = _off(cs, m, dt)
    u = _clip(u, dpmax)
    cs[C.DP] = u
    cs[C.TICK] += 1.0
    cs[C.T] = t
    if math.isfinite(angle):
        cs[C.ANGLE_PREV] = angle
    return u


@jit
def bumpless(cs: Vec, law: int, g: Vec, m: Vec, y: Vec, ref: Vec) -> None:
    """Make `law` with gains `g` take over from the current Δp command without a step.

    The integrator next to the output is set so that the law's output at this instant
    equals the command already on the valves (simple-pid's set_auto_mode(last_output) idea).
    In the cascades that is the inner one: the outer integral carries over between cascades
    (a retune or PI-PI ↔ PI-MBPI) and starts at zero otherwise, so the torque reference is
    what the outer loop asks for now and no stale bias has to bleed off through the slow
    outer integrator. Used for a controller switch and a gain change alike. A tripped
    controller stays off.
    """
    if cs[C.FAULT] != 0.0:
        cs[C.LAW] = Law.OFF.value
        return
    previous = int(cs[C.LAW])
    dp = cs[C.DP] if math.isfinite(cs[C.DP]) else 0.0
    dpmax = m[M.DPMAX]
    angle = y[Y.ANGLE] if math.isfinite(y[Y.ANGLE]) else cs[C.ANGLE_PREV]
    e = ref[R.ANGLE] - angle
    if law == Law.PID:
        if previous != Law.PID:
            cs[C.DTERM] = 0.0
        cs[C.I_PID] = _clip(dp - g[G.KP] * e - cs[C.DTERM], dpmax)
    elif law == Law.PI_PI or law == Law.PI_MBPI or law == Law.TORQUE or law == Law.PI_MBPI_ADAPTIVE:
        if law == Law.PI_MBPI_ADAPTIVE and previous != Law.PI_MBPI_ADAPTIVE:
            estimator_reset(cs, y)  # a switch starts at the model
        elif law == Law.PI_MBPI_ADAPTIVE:
            estimator_bound(cs, g)  # a retune keeps the estimate, within the range judged now
        # The torque the law's next tick computes: the estimate's under the adaptive law, else the
        # model's (not an estimate's left from before); its feedforward likewise.
        ar2, br, c, d = estimated_model(cs, m, law == Law.PI_MBPI_ADAPTIVE)
        tau_ff, dp_ff = feedforward_of(ar2, br, m[M.J], c, d, m[M.TC], ref)
        cs[C.TAU_EST] = actuator_torque(ar2, br, c, d, angle, cs[C.VEL], cs[C.DP_MEAS])
        limit = g[G.TAU_LIMIT]
        if law == Law.TORQUE:
            tau_fb = y[Y.TORQUE] if g[G.TAU_SENSORS] != 0.0 else cs[C.TAU_EST]
            cs[C.TAU_REF] = _clip(ref[R.TORQUE], limit)
            ff = 0.0
        else:
            tau_fb = y[Y.TORQUE] if law == Law.PI_PI else cs[C.TAU_EST]
            if previous != Law.PI_PI and previous != Law.PI_MBPI and previous != Law.PI_MBPI_ADAPTIVE:
                cs[C.I_POS] = 0.0
            cs[C.I_POS] = _clip(cs[C.I_POS], limit)
            extra = _outer_extra(cs, g, ref, tau_ff)
            cs[C.TAU_REF] = _clip(g[G.KP_POS] * e + cs[C.I_POS] + extra, limit)
            ff = g[G.FF] * dp_ff
        e_tau = cs[C.TAU_REF] - tau_fb
        cs[C.I_TAU] = _clip(dp - g[G.KP_TAU] * e_tau - ff, dpmax)
    elif law == Law.RELAY:
        cs[C.RELAY] = 1.0 if e >= 0.0 else -1.0
    cs[C.LAW] = law
    cs[C.TICK] = 0.0


def reset_fault(cs: Vec) -> None:
    """Clear a latched fault; the controller stays off until a law is switched on."""
    cs[C.FAULT] = 0.0
    cs[C.FAULT_T] = np.nan
    cs[C.LAW] = Law.OFF.value
