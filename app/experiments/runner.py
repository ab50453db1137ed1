"""The headless runner: a plan, a controller and a plant in, signals and metrics out.

Runs in simulated time as fast as the compiled engine allows. The same plan and
controller run live in the real-time loop; only the clock differs.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from app.channels import CHANNELS, TICK_HZ
from app.control.gains import ControllerSpec, model_vector, resolve
from app.control.layout import N_REF
from app.control.state import new_cstate, rest_measurement, switch
from app.experiments._engine import simulate
from app.experiments.plans import Plan, metrics_of
from app.experiments.program import (
    N_PROGRAM_OUT,
    OUT_DP,
    Prog,
    apply_plan_gains,
    is_open_loop,
    plan_law,
    reference_table,
)
from drivers.params import JointParams
from drivers.sim.params import P, PlantParams
from drivers.sim.plant import new_state

log = logging.getLogger(__name__)

DT_S = 1.0 / TICK_HZ


@dataclass
class SimResult:
    """What one headless run produced: every channel at 2 kHz, and how long it took."""

    plan: Plan
    spec: ControllerSpec
    gains: dict[str, float]
    plant: PlantParams
    model: JointParams
    seed: int
    data: npt.NDArray[np.float64]
    sim_wall_s: float
    metrics: dict[str, Any] = field(default_factory=dict)

    def channels(self) -> dict[str, npt.NDArray[np.float64]]:
        """The signals by name (views into data, no copies)."""
        return {name: self.data[:, i] for i, name in enumerate(CHANNELS)}

    @property
    def sim_s(self) -> float:
        return float(self.data.shape[0] * DT_S)


def simulate_plan(
    plan: Plan,
    controller: str = "pi-mbpi",
    gains: dict[str, Any] | None = None,
    plant: PlantParams | None = None,
    model: JointParams | None = None,
    seed: int = 0,
    duration_s: float | None = None,
) -> SimResult:
    """Run `plan` with the named controller on the simulator, in simulated time.

    `gains` override the preset's; `model` is the controller's belief about the joint
    (defaults to the nominal eq. 3 values, so changing `plant` creates model mismatch).
    """
    spec, g_model = resolve(controller, gains)
    plant = plant or PlantParams()
    model = model or JointParams()
    duration = plan.duration_s if duration_s is None else duration_s
    n = round(duration * TICK_HZ)
    t: npt.NDArray[np.float64] = np.arange(n, dtype=np.float64) * DT_S
    prog = plan.program()
    table = np.empty((n, N_PROGRAM_OUT))
    reference_table(prog, t, table)
    ref = np.ascontiguousarray(table[:, :N_REF])
    law, sensors = plan_law(prog, spec.law)
    pp = plant.to_array()
    clamp = float(prog[Prog.CLAMP])
    if np.isfinite(clamp):
        pp[P.CLAMPED] = 1.0
        pp[P.CLAMP_ANGLE] = clamp
    x = new_state(pp, clamp if np.isfinite(clamp) else 0.0)
    m = model_vector(model)
    g = g_model.to_vector()
    apply_plan_gains(prog, g, sensors)
    cs = new_cstate()
    switch(cs, law, g, m, rest_measurement(float(x[0])), ref[0])
    dp_open = np.ascontiguousarray(table[:, OUT_DP]) if is_open_loop(prog) else np.empty(0)
    load_kg = float(prog[Prog.LOAD_KG])
    load_tick = max(0, round(float(prog[Prog.LOAD_AT]) * TICK_HZ)) if load_kg > 0.0 else -1
    j_loaded = plant.inertia_with_load(load_kg)
    out = np.empty((n, len(CHANNELS)))
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    simulate(x, pp, rng, cs, g, m, ref, dp_open, load_tick, j_loaded, DT_S, out)
    wall = time.perf_counter() - t0
    return SimResult(plan, spec, g_model.model_dump(), plant, model, seed, out, wall)


def run_metrics(result: SimResult) -> dict[str, Any]:
    """The metrics of a headless run."""
    return metrics_of(result.plan, result.data, result.model.dp_max)
