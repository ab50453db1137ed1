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
