"""The compiled part of one real-time tick: supervise, follow the plan, control, record.

The Python loop around it only waits for the deadline, talks to the driver and handles
commands; everything per tick that is arithmetic happens here, in one call.
"""

from __future__ import annotations

import enum

import numpy as np
import numpy.typing as npt

from app.control.compiled import tick
from app.control.frames import frame_to_meas, open_loop, record_sample
from app.control.layout import N_REF, C, M
from app.experiments.program import OUT_DP, Prog, is_open_loop, reference_at
from app.rt.safety import supervise
from drivers.jit import jit
from drivers.protocol import Status

Vec = npt.NDArray[np.float64]


@enum.unique
class PL(enum.IntEnum):
    """Plan execution vector: where the running plan is."""

    ACTIVE = 0  # 1 while a plan runs
    T0 = 1  # loop time at the plan's start, s
    DONE = 2  # set by the core when the plan's time is up
    T = 3  # plan time of the last tick, s


N_PLAN = len(PL)


def new_plan_state() -> Vec:
    return np.zeros(N_PLAN)


@jit
def rt_tick(
    cs: Vec,
    g: Vec,
    m: Vec,
    y: Vec,
    ref: Vec,
    frame: Vec,
    status: int,
    sup: Vec,
    supcfg: Vec,
    prog: Vec,
    plan: Vec,
    prog_out: Vec,
    t: float,
    dt: float,
    inertia: float,
    sample: Vec,
    col: int = 0,
) -> float:
    """One tick: returns the Δp command and fills `sample` (a 1 × channels table).

    With a plan active the reference comes from its program at plan time (`col`: the joint's
    column of a path over several joints); otherwise `ref` holds the operator's set-point. A
    stale frame (status not OK) is not re-read: the controller keeps the last measurement until
    the supervisor's timeout trips it.
    """
    if status == Status.OK:
        frame_to_meas(frame, m, y)
    supervise(sup, supcfg, cs, y, status, t, dt)
    active = plan[PL.ACTIVE] != 0.0
    open_loop_run = False
    if active:
        tp = t - plan[PL.T0]
        if tp > prog[Prog.DURATION] - 0.5 * dt:
            plan[PL.DONE] = 1.0  # this tick is the first after the plan: the loop ends it
        else:
            plan[PL.T] = tp
            reference_at(prog, tp, prog_out, col)
            for i in range(N_REF):
                ref[i] = prog_out[i]
            open_loop_run = is_open_loop(prog)
    dp = tick(cs, g, m, y, ref, t, dt)
    tripped = cs[C.FAULT] != 0.0
    dp_max = m[M.DPMAX]
    dp_plan = prog_out[OUT_DP]
    if open_loop_run:
        dp = open_loop(tripped, dp_max, dp, dp_plan)
        cs[C.DP] = dp  # the command on the valves: a trip's ramp and a switch start from it
    record_sample(sample, 0, t, ref, frame, y, cs, dp, inertia)
    return dp
