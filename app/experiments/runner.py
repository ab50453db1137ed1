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
from app.experiments._engine import simulate, simulate_rig
from app.experiments.plans import Plan, metrics_of
from app.experiments.program import (
    N_PROGRAM_OUT,
    OUT_DP,
    Prog,
    is_open_loop,
    plan_gains,
    reference_table,
)
from drivers.params import JointParams
from drivers.sim.driver import noise_rng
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


@dataclass
class _JointSetup:
    """One joint's vectors for the engine, ready to run: plant, control, reference, open-loop command."""

    x: npt.NDArray[np.float64]
    pp: npt.NDArray[np.float64]
    cs: npt.NDArray[np.float64]
    g: npt.NDArray[np.float64]
    m: npt.NDArray[np.float64]
    ref: npt.NDArray[np.float64]
    dp_open: npt.NDArray[np.float64]  # empty: the controller runs
    load_tick: int
    j_loaded: float


def _setup(
    prog: npt.NDArray[np.float64] | None,
    spec: ControllerSpec,
    g_model: Any,
    plant: PlantParams,
    model: JointParams,
    n: int,
    limit_rad: float | None = None,
    column: int = 0,
) -> _JointSetup:
    """A joint's vectors for n ticks of a plan's program; None: it holds its rest angle under its
    controller (a rig's joint that the plan does not target). `limit_rad`: a rig joint's angle limit
    tighter than its muscles' (the controller trips there, less the margin, as the live loop);
    `column`: the joint's column of a path that drives several."""
    pp = plant.to_array()
    m = model_vector(model, limit_rad=limit_rad)
    g = g_model.to_vector()
    cs = new_cstate()
    if prog is None:
        x = new_state(pp, 0.0)
        ref = np.zeros((n, N_REF))
        switch(cs, spec.law, g, m, rest_measurement(float(x[0])), ref[0])
        return _JointSetup(x, pp, cs, g, m, ref, np.empty(0), -1, plant.J)
    t: npt.NDArray[np.float64] = np.arange(n, dtype=np.float64) * DT_S
    table = np.empty((n, N_PROGRAM_OUT))
    reference_table(prog, t, table, column)
    ref = np.ascontiguousarray(table[:, :N_REF])
    law = plan_gains(prog, spec.law, g)
    clamp = float(prog[Prog.CLAMP])
    if np.isfinite(clamp):
        pp[P.CLAMPED] = 1.0
        pp[P.CLAMP_ANGLE] = clamp
    x = new_state(pp, clamp if np.isfinite(clamp) else 0.0)
    switch(cs, law, g, m, rest_measurement(float(x[0])), ref[0])
    dp_open = np.ascontiguousarray(table[:, OUT_DP]) if is_open_loop(prog) else np.empty(0)
    load_kg = float(prog[Prog.LOAD_KG])
    load_tick = max(0, round(float(prog[Prog.LOAD_AT]) * TICK_HZ)) if load_kg > 0.0 else -1
    return _JointSetup(x, pp, cs, g, m, ref, dp_open, load_tick, plant.inertia_with_load(load_kg))


def joint_rng(seed: int, stream: int) -> np.random.Generator:
    """A joint's noise generator in a run with `seed`: its stream is the joint's `noise_stream` (by
    default its index in its rig: app.rigs.model.Rig.noise_streams). The live simulator's rule
    (drivers.sim.driver.noise_rng): stream 0 is default_rng(seed), as a one-joint run has always
    had (its runs and figures stay what they were); stream k > 0 is default_rng([seed, k])."""
    return noise_rng(seed, stream)


def simulate_plan(
    plan: Plan,
    controller: str = "pi-mbpi",
    gains: dict[str, Any] | None = None,
    plant: PlantParams | None = None,
    model: JointParams | None = None,
    seed: int = 0,
    duration_s: float | None = None,
    stream: int = 0,
    limit_rad: float | None = None,
) -> SimResult:
    """Run `plan` with the named controller on the simulator, in simulated time.

    `gains` override the preset's; `model` is the controller's belief about the joint
    (defaults to the nominal eq. 3 values, so changing `plant` creates model mismatch);
    `stream` is the joint's noise stream (joint_rng: a rig's joint run alone as in its rig);
    `limit_rad` a rig joint's angle limit.
    """
    spec, g_model = resolve(controller, gains)
    plant = plant or PlantParams()
    model = model or JointParams()
    duration = plan.duration_s if duration_s is None else duration_s
    n = round(duration * TICK_HZ)
    j = _setup(plan.program(), spec, g_model, plant, model, n, limit_rad)
    out = np.empty((n, len(CHANNELS)))
    rng = joint_rng(seed, stream)
    t0 = time.perf_counter()
    simulate(j.x, j.pp, rng, j.cs, j.g, j.m, j.ref, j.dp_open, j.load_tick, j.j_loaded, DT_S, out)
    wall = time.perf_counter() - t0
    return SimResult(plan, spec, g_model.model_dump(), plant, model, seed, out, wall)


@dataclass(frozen=True)
class RigJointRun:
    """One joint of a rig run: its name, what it ran on, whether the plan targeted it, and its noise
    stream (joint_rng)."""

    name: str
    plant: PlantParams
    model: JointParams
    targeted: bool
    stream: int
    limit_rad: float | None = None  # its angle limit, when tighter than its muscles'
    column: int = 0  # its column of a path plan that drives several joints


def simulate_rig_plan(
    plan: Plan,
    joints: list[RigJointRun],
    controller: str = "pi-mbpi",
    gains: dict[str, Any] | None = None,
    seed: int = 0,
    duration_s: float | None = None,
) -> list[SimResult]:
    """Run `plan` on the rig's targeted joints while every other joint holds its rest angle, each
    under the named controller, all in one compiled engine tick by tick; one SimResult per joint,
    in the rig's order. The joints are uncoupled: each gives, bit for bit, the run it gives alone
    with its generator (joint_rng)."""
    if not joints:
        raise ValueError("joints: a rig has at least one")
    spec, g_model = resolve(controller, gains)
    duration = plan.duration_s if duration_s is None else duration_s
    n = round(duration * TICK_HZ)
    prog = plan.program()
    setups = [_setup(prog if jr.targeted else None, spec, g_model, jr.plant, jr.model, n, jr.limit_rad, jr.column)
              for jr in joints]  # fmt: skip
    rows = [np.stack([getattr(js, f) for js in setups]) for f in ("x", "pp", "cs", "g", "m", "ref")]
    x, pp, cs, g, m, ref = rows
    open_loop = np.array([js.dp_open.size == n for js in setups])
    dp_open = np.stack([js.dp_open if js.dp_open.size == n else np.zeros(n) for js in setups])
    load_tick = np.array([js.load_tick for js in setups], dtype=np.int64)
    j_loaded = np.array([js.j_loaded for js in setups])
    rngs = tuple(joint_rng(seed, jr.stream) for jr in joints)
    out = np.empty((len(joints), n, len(CHANNELS)))
    t0 = time.perf_counter()
    simulate_rig(x, pp, rngs, cs, g, m, ref, dp_open, open_loop, load_tick, j_loaded, DT_S, out)
    wall = time.perf_counter() - t0
    return [SimResult(plan, spec, g_model.model_dump(), jr.plant, jr.model, seed, out[i], wall)
            for i, jr in enumerate(joints)]  # fmt: skip


def run_metrics(result: SimResult) -> dict[str, Any]:
    """The metrics of a headless run."""
    return metrics_of(result.plan, result.data, result.model.dp_max)
