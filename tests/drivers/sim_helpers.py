"""Plain helpers for the driver tests: plants at rest and open-loop runs at the 2 kHz tick."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from drivers.protocol import N_SENSORS, Hardware, Status, new_sensor_frame
from drivers.sim import plant as _plant
from drivers.sim.driver import SimHardware
from drivers.sim.params import PlantParams

PERIOD_S = 1.0 / 2000.0
"""The paper's 2 kHz control period (section 4.1)."""

Vec = npt.NDArray[np.float64]


def plant_params(**changes: Any) -> PlantParams:
    """The default simulated testbed with some fields changed (validated like a run file)."""
    return PlantParams.model_validate({**PlantParams().model_dump(), **changes})


def quiet_params(**changes: Any) -> PlantParams:
    """The plant eqs. 3–8 describe: no friction, no sensor noise (other fields as given)."""
    return plant_params(**{"hysteresis": 0.0, "pressure_noise": 0.0, "force_noise": 0.0, **changes})


def make_sim(params: PlantParams | None = None, seed: int = 0, angle_rad: float = 0.0) -> SimHardware:
    """A SimHardware configured and activated: at rest, co-contraction, t = 0."""
    sim = SimHardware(params, seed=seed, angle_rad=angle_rad)
    assert sim.configure() == Status.OK
    assert sim.activate() == Status.OK
    return sim


def dp_schedule(dp_kgcm2: float | Vec, n_ticks: int) -> Vec:
    """A Δp command per tick: a constant (a step at t = 0) or an array of n_ticks values."""
    dp = np.broadcast_to(np.asarray(dp_kgcm2, dtype=float), (n_ticks,))
    return np.array(dp)


def run_hw(hw: Hardware, dp_kgcm2: float | Vec, n_ticks: int, t0_s: float = 0.0) -> Vec:
    """Open-loop run through the Protocol: frame k is read after k writes (time t0 + k·T).

    Returns an (n_ticks + 1, N_SENSORS) array; every read must succeed, and every write of a
    finite command (a non-finite one is refused with ERROR, the valves holding Δp = 0).
    """
    dp = dp_schedule(dp_kgcm2, n_ticks)
    frames = np.empty((n_ticks + 1, N_SENSORS))
    out = new_sensor_frame()
    assert hw.read(t0_s, PERIOD_S, out) == Status.OK
    frames[0] = out
    for k in range(n_ticks):
        t = t0_s + k * PERIOD_S
        expected = Status.OK if np.isfinite(dp[k]) else Status.ERROR
        assert hw.write(t, PERIOD_S, float(dp[k])) == expected
        assert hw.read(t + PERIOD_S, PERIOD_S, out) == Status.OK
        frames[k + 1] = out
    return frames


def run_plant(pp: Vec, dp_kgcm2: float | Vec, n_ticks: int, x: Vec | None = None) -> Vec:
    """Open-loop run of the compiled plant itself (no sensors): row k is the state after k ticks.

    Cheaper than run_hw for long sweeps; `x` (advanced in place) defaults to rest at φ = 0.
    """
    dp = dp_schedule(dp_kgcm2, n_ticks)
    if x is None:
        x = _plant.new_state(pp)
    states = np.empty((n_ticks + 1, _plant.N_STATE))
    states[0] = x
    for k in range(n_ticks):
        _plant.advance(x, pp, float(dp[k]), PERIOD_S)
        states[k + 1] = x
    return states


def crossings(x: Vec, y: Vec, level: float = 0.0) -> tuple[Vec, Vec, Vec]:
    """Where x crosses `level`, by linear interpolation: (index, direction ±1, y there)."""
    s = x - level
    idx = np.nonzero(np.sign(s[:-1]) * np.sign(s[1:]) < 0)[0]
    frac = s[idx] / (s[idx] - s[idx + 1])
    y_at = y[idx] + frac * (y[idx + 1] - y[idx])
    return idx.astype(float) + frac, np.sign(s[idx + 1] - s[idx]), y_at


def peak_times(y: Vec, dt_s: float) -> Vec:
    """Times of the local maxima of a sampled signal, refined by a parabola through 3 samples."""
    k = np.nonzero((y[1:-1] > y[:-2]) & (y[1:-1] >= y[2:]))[0] + 1
    a, b, c = y[k - 1], y[k], y[k + 1]
    offset = 0.5 * (a - c) / (a - 2.0 * b + c)
    return (k + offset) * dt_s
