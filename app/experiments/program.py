"""A plan's reference as a compact numeric program, evaluated by compiled code.

One implementation of every reference trajectory: the headless runner evaluates it over
a whole run, the real-time loop one tick at a time (a plan arrives there as this vector
through the command mailbox, already validated, so the loop parses nothing).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from app.control.layout import G_RELAY_DP as LAW_G_RELAY_DP
from app.control.layout import G_RELAY_H as LAW_G_RELAY_H
from app.control.layout import G_TAU_SENSORS, N_REF, R_ACC, R_ANGLE, R_JERK, R_TORQUE, R_VEL, Law
from drivers._jit import jit

# Program layout (float64 vector).
G_KIND = 0  # one of the K_* kinds below
G_DURATION = 1  # s
G_INITIAL = 2  # value before the first step
G_AMP = 3  # sine amplitude, rad
G_OMEGA = 4  # sine angular frequency, rad/s
G_OFFSET = 5  # sine offset, rad
G_LOAD_KG = 6  # load attached during the plan (0: none)
G_LOAD_AT = 7  # s
G_CLAMP = 8  # clamp angle, rad (NaN: joint free)
G_HOLD = 9  # angle held by a torque plan's position reference, rad
G_NSTEPS = 10
G_RELAY_DP = 11  # relay plan: amplitude d, kg/cm²
G_RELAY_H = 12  # relay plan: hysteresis ε, rad
G_STEPS = 16  # (time_s, value) pairs from here
MAX_STEPS = 64
PROGRAM_LEN = G_STEPS + 2 * MAX_STEPS

K_HOLD = 0.0  # no trajectory: hold G_INITIAL
K_ANGLE_STEPS = 1.0
K_SINE = 2.0
K_TORQUE_STEPS = 3.0
K_DP_STEPS = 4.0  # open loop: the steps are Δp commands, kg/cm²
K_RELAY = 5.0  # relay auto-tuning: hold G_INITIAL under the relay law

R_DP = N_REF  # the open-loop Δp command sits after the reference vector
N_PROGRAM_OUT = N_REF + 1


TORQUE_LAWS = (Law.TORQUE, Law.PI_PI, Law.PI_MBPI)


def plan_law(prog: npt.NDArray[np.float64], law: Law) -> tuple[Law, bool]:
    """The law a plan runs with a controller of `law`, and whether its torque loop uses the sensors.

    A torque plan (joint clamped) runs the controller's inner loop alone, on the force sensors
    for PI-PI; an open-loop plan drives the valves itself (the law stays off). One rule for the
    headless runner and the live loop. Raises ValueError when the controller has no torque loop.
    """
    if math.isfinite(prog[G_CLAMP]):
        if law not in TORQUE_LAWS:
            raise ValueError("controller: a torque plan needs a torque loop (torque, pi-pi or pi-mbpi)")
        return Law.TORQUE, law == Law.PI_PI
    if prog[G_KIND] == K_DP_STEPS:
        return Law.OFF, False
    if prog[G_KIND] == K_RELAY:
        return Law.RELAY, False
    return law, False


def apply_plan_gains(prog: npt.NDArray[np.float64], g: npt.NDArray[np.float64], sensors: bool) -> None:
    """What a plan imposes on the gains vector: the torque source, the relay's d and ε."""
    if sensors:
        g[G_TAU_SENSORS] = 1.0  # PI-PI's inner loop runs on the force sensors
    if prog[G_KIND] == K_RELAY:
        g[LAW_G_RELAY_DP] = prog[G_RELAY_DP]
        g[LAW_G_RELAY_H] = prog[G_RELAY_H]


def new_program(kind: float, duration_s: float) -> npt.NDArray[np.float64]:
    prog = np.zeros(PROGRAM_LEN)
    prog[G_KIND] = kind
    prog[G_DURATION] = duration_s
    prog[G_CLAMP] = np.nan
    return prog


def set_steps(prog: npt.NDArray[np.float64], steps: list[tuple[float, float]], initial: float) -> None:
    """Write (time_s, value) steps, sorted by time, at most MAX_STEPS."""
    if len(steps) > MAX_STEPS:
        raise ValueError(f"steps: at most {MAX_STEPS} (got {len(steps)})")
    prog[G_INITIAL] = initial
    prog[G_NSTEPS] = len(steps)
    for k, (t, v) in enumerate(sorted(steps)):
        prog[G_STEPS + 2 * k] = t
        prog[G_STEPS + 2 * k + 1] = v


@jit
def _step_value(prog: npt.NDArray[np.float64], t: float) -> float:
    value = prog[G_INITIAL]
    n = int(prog[G_NSTEPS])
    for k in range(n):
        t_k = prog[G_STEPS + 2 * k]
        v_k = prog[G_STEPS + 2 * k + 1]
        if t >= t_k:
            value = v_k
    return value


@jit
def reference_at(prog: npt.NDArray[np.float64], t: float, out: npt.NDArray[np.float64]) -> None:
    """The reference at plan time t into out (layout R_* then R_DP)."""
    kind = prog[G_KIND]
    amp = prog[G_AMP]
    w = prog[G_OMEGA]
    offset = prog[G_OFFSET]
    hold = prog[G_HOLD]
    steps = _step_value(prog, t)
    for i in range(out.size):
        out[i] = 0.0
    if kind == K_ANGLE_STEPS:
        out[R_ANGLE] = steps
    elif kind == K_SINE:
        s = math.sin(w * t)
        c = math.cos(w * t)
        out[R_ANGLE] = offset + amp * s
        out[R_VEL] = amp * w * c
        out[R_ACC] = -amp * w * w * s
        out[R_JERK] = -amp * w * w * w * c
    elif kind == K_TORQUE_STEPS:
        out[R_ANGLE] = hold
        out[R_TORQUE] = steps
    elif kind == K_DP_STEPS:
        out[R_DP] = steps
    else:
        out[R_ANGLE] = prog[G_INITIAL]


@jit
def reference_table(prog: npt.NDArray[np.float64], t_s: npt.NDArray[np.float64], out: npt.NDArray[np.float64]) -> None:
    """reference_at for every time of a run (rows of out)."""
    for k in range(t_s.size):
        reference_at(prog, t_s[k], out[k])
