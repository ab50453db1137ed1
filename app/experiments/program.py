"""A plan's reference as a compact numeric program, evaluated by compiled code.

One implementation of every reference trajectory: the headless runner evaluates it over
a whole run, the real-time loop one tick at a time (a plan arrives there as this vector
through the command mailbox, already validated, so the loop parses nothing).
"""

from __future__ import annotations

import enum
import math

import numpy as np
import numpy.typing as npt

from app.control.laws import LAWS
from app.control.layout import N_REF, G, Law, R
from drivers.jit import jit


@enum.unique
class Prog(enum.IntEnum):
    """Program layout (float64 vector)."""

    KIND = 0  # a ProgKind
    DURATION = 1  # s
    INITIAL = 2  # value before the first step
    AMP = 3  # sine amplitude, rad
    OMEGA = 4  # sine angular frequency, rad/s
    OFFSET = 5  # sine offset, rad
    LOAD_KG = 6  # load attached during the plan (0: none)
    LOAD_AT = 7  # s
    CLAMP = 8  # clamp angle, rad (NaN: joint free)
    HOLD = 9  # angle held by a torque plan's position reference, rad
    NSTEPS = 10
    RELAY_DP = 11  # relay plan: amplitude d, kg/cm²
    RELAY_H = 12  # relay plan: hysteresis ε, rad
    RAMP = 13  # multisine plan: fade-in and fade-out time, s
    STEPS = 16  # (time_s, value) pairs from here to the end (a multisine's (ω, phase) pairs); 14–15 free


MAX_STEPS = 64
MAX_LOAD_KG = 5.0
"""The heaviest load a plan attaches (the simulator's), kg."""
PROGRAM_LEN = Prog.STEPS + 2 * MAX_STEPS


@enum.unique
class ProgKind(enum.IntEnum):
    """What a program's reference is (stored float-coded in prog[Prog.KIND])."""

    HOLD = 0  # no trajectory: hold Prog.INITIAL
    ANGLE_STEPS = 1
    SINE = 2
    TORQUE_STEPS = 3
    DP_STEPS = 4  # open loop: the steps are Δp commands, kg/cm²
    RELAY = 5  # relay auto-tuning: hold Prog.INITIAL under the relay law
    DP_MULTISINE = 6  # open loop: Δp = INITIAL + AMP Σ sin(ω_k t + φ_k), faded in and out over RAMP
    ANGLE_PATH = 7  # a joint-space path: minimum-jerk segments through waypoints, a column per joint


# A path's words from Prog.STEPS: its NSTEPS waypoint times, then per column (NCOLS of them) the
# rig joint it drives (an index), its start angle (the loop writes its joint's reference there at
# the start), and its NSTEPS angles. A one-joint plan's program is one column driving its joint.
PATH_COLS = Prog.HOLD  # a path program's column count (HOLD is a torque plan's word)


OPEN_LOOP_KINDS = (ProgKind.DP_STEPS, ProgKind.DP_MULTISINE)
"""Programs that drive the valves themselves (identification): no controller runs."""


OUT_DP = N_REF  # the program's output: the reference vector (layout R), then the open-loop Δp command
N_PROGRAM_OUT = OUT_DP + 1


"""The laws with an inner torque loop (the adaptive one's runs on the model when clamped: a joint
that cannot move tells the estimator nothing)."""


def plan_law(prog: npt.NDArray[np.float64], law: Law) -> tuple[Law, bool]:
    """The law a plan runs with a controller of `law`, and whether its torque loop uses the sensors.

    A torque plan (joint clamped) runs the controller's inner loop alone, on the force sensors
    for PI-PI; an open-loop plan drives the valves itself (the law stays off). One rule for the
    headless runner and the live loop. Raises ValueError when the controller has no torque loop.
    """
    if math.isfinite(prog[Prog.CLAMP]):
        if not LAWS[law].torque_loop:
            raise ValueError("controller: a torque plan needs a torque loop (torque, pi-pi, pi-mbpi, pi-mbpi-adaptive)")
        return Law.TORQUE, law == Law.PI_PI
    if is_open_loop.py_func(prog):  # the same rule, interpreted: a check need not load numba (0.3 s)
        return Law.OFF, False
    if prog[Prog.KIND] == ProgKind.RELAY:
        return Law.RELAY, False
    return law, False


def apply_plan_gains(prog: npt.NDArray[np.float64], g: npt.NDArray[np.float64], sensors: bool) -> None:
    """What a plan imposes on the gains vector: the torque source, the relay's d and ε."""
    if sensors:
        g[G.TAU_SENSORS] = 1.0  # PI-PI's inner loop runs on the force sensors
    if prog[Prog.KIND] == ProgKind.RELAY:
        g[G.RELAY_DP] = prog[Prog.RELAY_DP]
        g[G.RELAY_H] = prog[Prog.RELAY_H]


def plan_gains(prog: npt.NDArray[np.float64], law: Law, g: npt.NDArray[np.float64]) -> Law:
    """The law a plan runs with a controller of `law` (plan_law), what it imposes written into the
    gains vector `g` (apply_plan_gains): one step for the loop, the headless runner and the check of a
    rig joint's sensors. ValueError (nothing written) when the controller has no torque loop."""
    run_law, sensors = plan_law(prog, law)
    apply_plan_gains(prog, g, sensors)
    return run_law


def new_program(kind: ProgKind, duration_s: float) -> npt.NDArray[np.float64]:
    """An empty program of `kind`: the joint free (no clamp), no steps, no load."""
    prog = np.zeros(PROGRAM_LEN)
    prog[Prog.KIND] = float(kind)
    prog[Prog.DURATION] = duration_s
    prog[Prog.CLAMP] = np.nan
    return prog


def set_steps(prog: npt.NDArray[np.float64], steps: list[tuple[float, float]], initial: float) -> None:
    """Write (time_s, value) steps, sorted by time, at most MAX_STEPS."""
    if len(steps) > MAX_STEPS:
        raise ValueError(f"steps: at most {MAX_STEPS} (got {len(steps)})")
    prog[Prog.INITIAL] = initial
    prog[Prog.NSTEPS] = len(steps)
    for k, (t, v) in enumerate(sorted(steps)):
        prog[Prog.STEPS + 2 * k] = t
        prog[Prog.STEPS + 2 * k + 1] = v


def angle_extent_rad(prog: npt.NDArray[np.float64]) -> float:
    """The largest |reference angle| the program can ask for, and its clamp angle: what must lie
    within the joint limits. The same cases as reference_at, bounded over the whole run, so a
    plan is checked once at its start (the model's bound, the rig's limit), never per tick.
    A program with a non-finite number (other than CLAMP's NaN, the joint free) gives inf.
    """
    finite = np.isfinite(prog)
    clamp = float(prog[Prog.CLAMP])
    finite[Prog.CLAMP] = not math.isinf(clamp)
    if not finite.all():
        return math.inf
    kind = int(prog[Prog.KIND])
    n = min(max(int(prog[Prog.NSTEPS]), 0), MAX_STEPS)
    if kind == ProgKind.ANGLE_STEPS:
        targets = prog[Prog.STEPS + 1 : Prog.STEPS + 2 * n : 2]
        extent = max(abs(float(prog[Prog.INITIAL])), float(np.max(np.abs(targets), initial=0.0)))
    elif kind == ProgKind.SINE:
        extent = abs(float(prog[Prog.OFFSET])) + abs(float(prog[Prog.AMP]))
    elif kind == ProgKind.TORQUE_STEPS:
        extent = abs(float(prog[Prog.HOLD]))
    elif kind == ProgKind.ANGLE_PATH:
        extent = max((path_extent_rad(prog, c) for c in range(path_columns(prog))), default=0.0)
    elif kind in OPEN_LOOP_KINDS:
        extent = 0.0  # open loop: no angle reference (its Δp is bounded by the plan; the supervisor watches)
    else:
        extent = abs(float(prog[Prog.INITIAL]))
    return max(extent, abs(clamp)) if math.isfinite(clamp) else extent


@jit
def is_open_loop(prog: npt.NDArray[np.float64]) -> bool:
    """Whether the program commands Δp itself (OPEN_LOOP_KINDS): the loop and the runner both ask this."""
    kind = int(prog[Prog.KIND])
    return kind == ProgKind.DP_STEPS or kind == ProgKind.DP_MULTISINE


def set_multisine(prog: npt.NDArray[np.float64], omegas: list[float], phases: list[float]) -> None:
    """Write a multisine's components as (ω rad/s, phase rad) pairs, at most MAX_STEPS."""
    if len(omegas) != len(phases) or len(omegas) > MAX_STEPS:
        raise ValueError(f"multisine: at most {MAX_STEPS} (ω, phase) components")
    prog[Prog.NSTEPS] = len(omegas)
    for k, (w, ph) in enumerate(zip(omegas, phases, strict=True)):
        prog[Prog.STEPS + 2 * k] = w
        prog[Prog.STEPS + 2 * k + 1] = ph


@jit
def _multisine_value(prog: npt.NDArray[np.float64], t: float) -> float:
    """The multisine's Δp at t: a sum of sines, faded in and out by a raised cosine over RAMP s."""
    n = int(prog[Prog.NSTEPS])
    total = 0.0
    for k in range(n):
        total += math.sin(prog[Prog.STEPS + 2 * k] * t + prog[Prog.STEPS + 2 * k + 1])
    ramp = prog[Prog.RAMP]
    edge = min(t, prog[Prog.DURATION] - t)
    fade = 1.0
    if ramp > 0.0 and edge < ramp:
        fade = 0.5 - 0.5 * math.cos(math.pi * max(edge, 0.0) / ramp)
    return prog[Prog.INITIAL] + fade * prog[Prog.AMP] * total


@jit
def _step_value(prog: npt.NDArray[np.float64], t: float) -> float:
    value = prog[Prog.INITIAL]
    n = int(prog[Prog.NSTEPS])
    for k in range(n):
        t_k = prog[Prog.STEPS + 2 * k]
        v_k = prog[Prog.STEPS + 2 * k + 1]
        if t >= t_k:
            value = v_k
    return value


def path_columns(prog: npt.NDArray[np.float64]) -> int:
    """How many joints a path program drives (0 for a program of another kind)."""
    return int(prog[PATH_COLS]) if prog[Prog.KIND] == ProgKind.ANGLE_PATH else 0  # (a NaN kind is none)


def path_size(n_points: int, n_columns: int) -> int:
    """The words a path of n_points waypoints over n_columns joints takes from Prog.STEPS."""
    return n_points + n_columns * (2 + n_points)


MIN_SEGMENT_S = 0.005
"""A path's shortest segment (and first waypoint's time): one outer-loop tick."""
MAX_PATH_WORDS = PROGRAM_LEN - Prog.STEPS
"""What a path may take: its waypoints times its joints, 2 + 3·6 + 6·16 ≤ 128 (16 waypoints for six)."""


def path_column_at(n_points: int, column: int) -> int:
    """Where a path column's words start (its joint, its start angle, then its angles)."""
    return Prog.STEPS + n_points + column * (2 + n_points)


def set_path(prog: npt.NDArray[np.float64], times_s: list[float], columns: list[tuple[int, list[float]]]) -> None:
    """Write a path: increasing waypoint times and per column (joint index, its angles at them)."""
    n, c = len(times_s), len(columns)
    if path_size(n, c) > MAX_PATH_WORDS:
        raise ValueError(f"waypoints: {n} for {c} joints take {path_size(n, c)} words; at most {MAX_PATH_WORDS}")
    prog[Prog.NSTEPS] = n
    prog[PATH_COLS] = c
    prog[Prog.STEPS : Prog.STEPS + n] = times_s
    for k, (joint, angles) in enumerate(columns):
        at = path_column_at(n, k)
        prog[at] = joint
        prog[at + 1] = 0.0  # its start angle: the joint's reference when the plan starts
        prog[at + 2 : at + 2 + n] = angles


def path_joint(prog: npt.NDArray[np.float64], column: int) -> int:
    """The rig joint (index) a path's column drives."""
    return int(prog[path_column_at(int(prog[Prog.NSTEPS]), column)])


def set_path_start(prog: npt.NDArray[np.float64], column: int, angle_rad: float) -> None:
    """A column's start angle: where its joint is held when the path starts (its first segment leaves it)."""
    n = int(prog[Prog.NSTEPS])
    prog[path_column_at(n, column) + 1] = angle_rad


def path_extent_rad(prog: npt.NDArray[np.float64], column: int) -> float:
    """The largest |angle| a path's column reaches (rest-to-rest segments stay between their ends)."""
    n = int(prog[Prog.NSTEPS])
    at = path_column_at(n, column)
    return float(np.max(np.abs(prog[at + 1 : at + 2 + n])))


@jit
def _path_value(prog: npt.NDArray[np.float64], t: float, col: int, out: npt.NDArray[np.float64]) -> None:
    """A path column at plan time t: the minimum-jerk segment from the last waypoint to the next,
    q = q0 + Δ (10 s³ − 15 s⁴ + 6 s⁵), s = (t − t0)/T, at rest at every waypoint (Flash & Hogan 1985),
    with its velocity, acceleration and jerk for the controllers' feedforward; past the last, held."""
    n = int(prog[Prog.NSTEPS])
    at = Prog.STEPS + n + col * (2 + n)
    t0 = 0.0
    q0 = prog[at + 1]
    for k in range(n):
        t1 = prog[Prog.STEPS + k]
        q1 = prog[at + 2 + k]
        if t < t1:
            T = t1 - t0
            s = (t - t0) / T
            d = q1 - q0
            s2 = s * s
            out[R.ANGLE] = q0 + d * s2 * s * (10.0 - 15.0 * s + 6.0 * s2)
            out[R.VEL] = d / T * 30.0 * s2 * (1.0 - 2.0 * s + s2)
            out[R.ACC] = d / (T * T) * 60.0 * s * (1.0 - 3.0 * s + 2.0 * s2)
            out[R.JERK] = d / (T * T * T) * 60.0 * (1.0 - 6.0 * s + 6.0 * s2)
            return
        t0 = t1
        q0 = q1
    out[R.ANGLE] = q0


@jit
def reference_at(prog: npt.NDArray[np.float64], t: float, out: npt.NDArray[np.float64], col: int = 0) -> None:
    """The reference at plan time t into out (layout R, then OUT_DP); `col`: a path's column (the
    joint's), which every other kind ignores."""
    kind = int(prog[Prog.KIND])
    amp = prog[Prog.AMP]
    w = prog[Prog.OMEGA]
    offset = prog[Prog.OFFSET]
    hold = prog[Prog.HOLD]
    steps = _step_value(prog, t)
    for i in range(out.size):
        out[i] = 0.0
    if kind == ProgKind.ANGLE_STEPS:
        out[R.ANGLE] = steps
    elif kind == ProgKind.SINE:
        s = math.sin(w * t)
        c = math.cos(w * t)
        out[R.ANGLE] = offset + amp * s
        out[R.VEL] = amp * w * c
        out[R.ACC] = -amp * w * w * s
        out[R.JERK] = -amp * w * w * w * c
    elif kind == ProgKind.TORQUE_STEPS:
        out[R.ANGLE] = hold
        out[R.TORQUE] = steps
    elif kind == ProgKind.DP_STEPS:
        out[OUT_DP] = steps
    elif kind == ProgKind.DP_MULTISINE:
        out[OUT_DP] = _multisine_value(prog, t)
    elif kind == ProgKind.ANGLE_PATH:
        _path_value(prog, t, col, out)
    else:
        out[R.ANGLE] = prog[Prog.INITIAL]


@jit
def reference_table(prog: npt.NDArray[np.float64], t_s: npt.NDArray[np.float64], out: npt.NDArray[np.float64],
                    col: int = 0) -> None:  # fmt: skip
    """reference_at for every time of a run (rows of out), of a path's column `col`."""
    for k in range(t_s.size):
        reference_at(prog, t_s[k], out[k], col)
