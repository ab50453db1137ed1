"""The simulator behind the hardware Protocol: what `--driver sim` runs against.

Each write advances the compiled plant by exactly the tick's period with the command held,
so a live run and a headless run of the same plan see the same plant.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from drivers.protocol import CompiledPlant, SensorFrame, Status
from drivers.sim import plant as _plant
from drivers.sim.params import P, PlantParams

log = logging.getLogger(__name__)

NOISE_BLOCK = 2048  # sensor samples of noise drawn at once


def noise_rng(seed: int, stream: int = 0) -> np.random.Generator:
    """A joint's sensor noise in a run with `seed`: stream 0 is default_rng(seed), as a one-joint
    run has always had; stream k > 0 is default_rng([seed, k]), independent of the others' (a rig's
    joints: app.rigs.model.Rig.noise_streams). The live simulator and the headless runs draw alike."""
    return np.random.default_rng(seed if stream == 0 else [seed, stream])


class SimHardware:
    """The simulated testbed: two Bridgestone muscles, PCU lags, friction, noisy sensors.

    Beyond the Protocol it offers what only a simulation can do: attach a load, clamp the
    joint, and change plant parameters on the fly.
    """

    name = "sim"
    simulated = True

    def __init__(self, params: PlantParams | None = None, seed: int = 0, angle_rad: float = 0.0,
                 stream: int = 0) -> None:  # fmt: skip
        """The plant `params` (the paper's by default), its noise stream `stream` of `seed` (noise_rng)."""
        self.params = params or PlantParams()
        self.seed = seed
        self.stream = stream
        self._angle0 = angle_rad
        self._pp = self.params.to_array()
        self._x = _plant.new_state(self._pp, angle_rad)
        self._rng = noise_rng(seed, stream)
        self._noise = np.empty(_plant.N_NOISE * NOISE_BLOCK)
        self.noise_k = self._noise.size
        self._load_kg = 0.0
        self.active = False
        self.last_dp_kgcm2 = 0.0

    # -- Protocol ---------------------------------------------------------------------------

    def configure(self) -> Status:
        """Build the plant at rest; the muscle fit of eq. 1 is checked here."""
        self._pp = self.params.to_array()
        self._pp[P.J] = self.params.inertia_with_load(self._load_kg)
        self._x = _plant.new_state(self._pp, self._angle0)
        self._rng = noise_rng(self.seed, self.stream)
        self.noise_k = self._noise.size
        return Status.OK

    def activate(self) -> Status:
        self.active = True
        return Status.OK

    def read(self, t_s: float, period_s: float, out: SensorFrame) -> Status:
        if not self.active:
            return Status.ERROR
        if self.noise_k == self._noise.size:
            # Draw noise in blocks: the same stream as one draw per sample, at a fraction
            # of the cost of handing the generator to compiled code every tick.
            self._rng.standard_normal(out=self._noise)
            self.noise_k = 0
        _plant.sense(self._x, self._pp, self._noise, self.noise_k, out)
        self.noise_k += _plant.N_NOISE
        return Status.OK

    def write(self, t_s: float, period_s: float, dp_cmd_kgcm2: float) -> Status:
        if not self.active:
            return Status.ERROR
        self.last_dp_kgcm2 = dp_cmd_kgcm2
        _plant.advance(self._x, self._pp, dp_cmd_kgcm2, period_s)  # the valves see 0 for a NaN
        return Status.OK if math.isfinite(dp_cmd_kgcm2) else Status.ERROR

    def deactivate(self) -> Status:
        """Stop in the safe state: Δp = 0 held until both muscles are back at p0.

        The plant is advanced with the valves at co-contraction for ten PCU time constants,
        as the real joint would relax, so a later activate starts at rest at p0.
        """
        if self.active:
            period = 1e-3
            for _ in range(round(10.0 * self.params.T_C / period)):
                _plant.advance(self._x, self._pp, 0.0, period)
        self.last_dp_kgcm2 = 0.0
        self.active = False
        return Status.OK

    def compiled_plant(self) -> CompiledPlant | None:
        """The arrays read() and write() work on, as they are now (configure and update_params
        replace them), for the compiled loop (app.rt.fastloop.run_sim) to run the same plant code.
        None when a subclass overrides read or write: its own I/O must run."""
        cls = type(self)
        if cls.read is not SimHardware.read or cls.write is not SimHardware.write:
            return None
        return CompiledPlant(self._x, self._pp, self._noise, self._rng)

    # -- simulation only --------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        return float(self._x[_plant.X.T])

    @property
    def angle_rad(self) -> float:
        """The true joint angle (not the encoder's)."""
        return float(self._x[_plant.X.PHI])

    @property
    def inertia_kgm2(self) -> float:
        return float(self._pp[P.J])

    def attach_load(self, load_kg: float) -> None:
        """Attach a point mass at the load arm (0.8 kg: J 0.0085 → 0.036 kg·m²)."""
        if not 0.0 <= load_kg <= 5.0:
            raise ValueError(f"load_kg: must lie within 0–5 kg (got {load_kg})")
        self._load_kg = load_kg
        self._pp[P.J] = self.params.inertia_with_load(load_kg)

    def detach_load(self) -> None:
        self.attach_load(0.0)

    def clamp(self, angle_rad: float | None) -> None:
        """Hold the joint fixed (the torque experiments) at an angle, or release it (None)."""
        if angle_rad is None:
            self._pp[P.CLAMPED] = 0.0
            return
        self._pp[P.CLAMPED] = 1.0
        self._pp[P.CLAMP_ANGLE] = angle_rad

    def update_params(self, **changes: Any) -> PlantParams:
        """Change plant parameters (T_C, hysteresis, ...) keeping the state; validated first."""
        new = PlantParams.model_validate({**self.params.model_dump(), **changes})
        pp = new.to_array()
        pp[P.J] = new.inertia_with_load(self._load_kg)
        pp[P.CLAMPED] = self._pp[P.CLAMPED]
        pp[P.CLAMP_ANGLE] = self._pp[P.CLAMP_ANGLE]
        self.params, self._pp = new, pp
        return new
