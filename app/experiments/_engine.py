"""The headless engine: plant, sensors and control tick composed in one compiled loop.

It calls the very functions the real-time loop calls (the sim driver's sense/advance and
app.control's tick), just without a clock, so a run is exact, repeatable and fast.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from app.control.compiled import tick
from app.control.frames import frame_to_meas, open_loop, record_sample
from app.control.layout import N_MEAS, C, M
from drivers.jit import jit
from drivers.protocol import N_SENSORS
from drivers.sim.params import P
from drivers.sim.plant import N_NOISE, advance, sense

Vec = npt.NDArray[np.float64]
Mat = npt.NDArray[np.float64]  # one row per joint


@jit
def joint_tick(
    k: int,
    dt: float,
    x: Vec,
    pp: Vec,
    rng: np.random.Generator,
    cs: Vec,
    g: Vec,
    m: Vec,
    r: Vec,
    open_loop_run: bool,
    dp_k: float,
    load_tick: int,
    j_loaded: float,
    out: npt.NDArray[np.float64],
    s: Vec,
    y: Vec,
    z: Vec,
) -> None:
    """Tick k of one joint: its noise, sensors, control (or the open-loop command dp_k), its row k
    of out, its plant advanced by dt. The one body of every headless run, alone or in a rig: a
    joint touches only its own vectors and generator, so in a rig of uncoupled joints each runs
    exactly the operations it runs alone (bit for bit). Every array element it needs is read before
    the branches (a read inside one keeps numba's reference counting in the loop: ~50 ns a tick)."""
    dp_max = m[M.DPMAX]
    if k == load_tick:
        pp[P.J] = j_loaded
    t = k * dt
    for i in range(N_NOISE):
        z[i] = rng.standard_normal()
    sense(x, pp, z, 0, s)
    frame_to_meas(s, m, y)
    dp = tick(cs, g, m, y, r, t, dt)
    tripped = cs[C.FAULT] != 0.0
    if open_loop_run:
        dp = open_loop(tripped, dp_max, dp, dp_k)
        cs[C.DP] = dp  # the command on the valves: a trip's ramp and a switch start from it
    record_sample(out, k, t, r, s, y, cs, dp, pp[P.J])
    advance(x, pp, dp, dt)


@jit
def simulate(
    x: Vec,
    pp: Vec,
    rng: np.random.Generator,
    cs: Vec,
    g: Vec,
    m: Vec,
    ref: npt.NDArray[np.float64],
    dp_open: Vec,
    load_tick: int,
    j_loaded: float,
    dt: float,
    out: npt.NDArray[np.float64],
) -> None:
    """Run len(ref) ticks of dt, recording one row of app.channels per tick into out.

    dp_open, when not empty, replaces the controller (open-loop identification). At
    load_tick (−1: never) the plant's inertia becomes j_loaded (a load attached).

    joint_tick's operations written out in the loop, not called: the call costs a one-joint run
    1.6× its time (7.0 against 4.4 ms for the 10 s sine, measured in one run; inlining it, 6.6). A
    rig's joints run joint_tick; tests/app/test_rig_engine.py holds the two equal, bit for bit.
    """
    n = ref.shape[0]
    s = np.empty(N_SENSORS)
    y = np.empty(N_MEAS)
    z = np.empty(N_NOISE)
    open_loop_run = dp_open.size == n
    dp_max = m[M.DPMAX]
    dp_plan = np.zeros(n) if not open_loop_run else dp_open
    for k in range(n):
        if k == load_tick:
            pp[P.J] = j_loaded
        t = k * dt
        for i in range(N_NOISE):
            z[i] = rng.standard_normal()
        sense(x, pp, z, 0, s)
        frame_to_meas(s, m, y)
        r = ref[k]
        dp = tick(cs, g, m, y, r, t, dt)
        dp_k = dp_plan[k]
        tripped = cs[C.FAULT] != 0.0
        if open_loop_run:
            dp = open_loop(tripped, dp_max, dp, dp_k)
            cs[C.DP] = dp  # the command on the valves: a trip's ramp and a switch start from it
        record_sample(out, k, t, r, s, y, cs, dp, pp[P.J])
        advance(x, pp, dp, dt)


@jit
def simulate_rig(
    x: Mat,
    pp: Mat,
    rngs: tuple[np.random.Generator, ...],
    cs: Mat,
    g: Mat,
    m: Mat,
    ref: npt.NDArray[np.float64],
    dp_open: Mat,
    open_loop: npt.NDArray[np.bool_],
    load_tick: npt.NDArray[np.int64],
    j_loaded: Vec,
    dt: float,
    out: npt.NDArray[np.float64],
) -> None:
    """A rig of uncoupled joints, tick by tick: each tick runs every joint's joint_tick in the rig's
    order. Row j of each matrix (and rngs[j], ref[j], out[j]) is joint j's: its plant state and
    parameters, control state, gains, model, reference table (n ticks), open-loop command
    (open_loop[j]: whether it replaces the controller), load tick and loaded inertia, samples."""
    n_joints, n = ref.shape[0], ref.shape[1]
    s = np.empty(N_SENSORS)
    y = np.empty(N_MEAS)
    z = np.empty(N_NOISE)
    for k in range(n):
        for j in range(n_joints):
            joint_tick(k, dt, x[j], pp[j], rngs[j], cs[j], g[j], m[j], ref[j, k], open_loop[j], dp_open[j, k],
                       load_tick[j],
                       j_loaded[j], out[j], s, y, z)  # fmt: skip
