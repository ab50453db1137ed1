"""The rig's joints as the control loop keeps them: each its driver, its model, its presets' gains
and its rows of the tick's vectors.

The compiled tick reads a rig as arrays with a row per joint (app.rt.fastloop.Tick); a `LiveJoint`
holds its joint's rows as views, so what Python changes between two ticks (a switch, a model, a
set-point) is what the next tick reads. The one-joint testbed is a rig of one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from app.control.compiled import bumpless
from app.control.gains import PRESETS, model_vector, resolve
from app.control.laws import sensors_read
from app.control.layout import N_MEAS, N_REF, C, Law, R, Y
from app.control.state import new_cstate
from app.names import PRESET_NAMES
from app.rt.commands import apply_gains
from app.rt.safety import new_supervisor, supervisor_config
from drivers.params import JointParams
from drivers.protocol import Capabilities, Hardware, capabilities, new_sensor_frame

Vec = npt.NDArray[np.float64]

ALL_SENSORS = frozenset({"encoder", "pressure", "force"})
"""The paper's rig measures everything (app.control.laws.sensors_read names them)."""


@dataclass(frozen=True)
class JointSpec:
    """One joint of the rig a loop runs: its name, its driver, the controller's model of it (None:
    the paper's), the calibration profile that model came from, a limit tighter than its muscles'."""

    name: str
    hw: Hardware
    model: JointParams | None = None
    calibration: str | None = None
    angle_limit_rad: float | None = None
    sensors: frozenset[str] = ALL_SENSORS
    """What the joint measures (app.rigs.model.Sensors' fields): a controller that reads another is refused."""


@dataclass(frozen=True)
class RigArrays:
    """The tick's per-joint vectors, a row per joint (the compiled tick's `Tick` takes them)."""

    cs: Vec
    g: Vec
    m: Vec
    y: Vec
    ref: Vec
    frame: Vec
    sup: Vec
    supcfg: Vec
    inertia: Vec
    status: npt.NDArray[np.int64]
    dp: Vec
    column: npt.NDArray[np.int64]


def rig_arrays(specs: list[JointSpec], models: list[JointParams], controller: str, timeout_s: float) -> RigArrays:
    """Every joint's vectors at rest: its model's vector, the controller's gains, the supervisor's
    settings for its model (missing packets trip after `timeout_s`)."""
    gains = resolve(controller)[1].to_vector()
    return RigArrays(
        cs=np.stack([new_cstate() for _ in specs]),
        g=np.stack([gains.copy() for _ in specs]),
        m=np.stack([model_vector(md, limit_rad=s.angle_limit_rad) for s, md in zip(specs, models, strict=True)]),
        y=np.zeros((len(specs), N_MEAS)),
        ref=np.zeros((len(specs), N_REF)),
        frame=np.stack([new_sensor_frame() for _ in specs]),
        sup=np.stack([new_supervisor() for _ in specs]),
        supcfg=np.stack([supervisor_config(md, timeout_s=timeout_s) for md in models]),
        inertia=np.array([md.J for md in models]),
        status=np.zeros(len(specs), dtype=np.int64),
        dp=np.zeros(len(specs)),
        column=np.full(len(specs), -1, dtype=np.int64),
    )


class LiveJoint:
    """Joint `index` of the loop's rig: its driver and features, model, presets' gains, the preset
    in force, and its rows of the rig's arrays (views)."""

    def __init__(self, index: int, spec: JointSpec, model: JointParams, arrays: RigArrays, controller: str,
                 simulated: bool) -> None:  # fmt: skip
        self.index = index
        self.name = spec.name
        self.hw = spec.hw
        caps = capabilities(spec.hw)
        self.caps: Capabilities = caps if simulated else replace(caps, load=None, params=None, clamp=None)
        self.model = model
        self.calibration = spec.calibration  # the profile `model` came from (None: the paper's, or --model)
        self.angle_limit_rad = spec.angle_limit_rad  # tighter than its muscles' (None: theirs)
        self.sensors = spec.sensors
        self.cs, self.g, self.m = arrays.cs[index], arrays.g[index], arrays.m[index]
        self.y, self.ref, self.frame = arrays.y[index], arrays.ref[index], arrays.frame[index]
        self.sup, self.supcfg = arrays.sup[index], arrays.supcfg[index]
        self._inertia = arrays.inertia[index : index + 1]
        self.gains = {n: resolve(n)[1].to_vector() for n in PRESET_NAMES}  # every preset keeps its own
        if self.lacks_sensors(PRESETS[controller].law, self.gains[controller]):
            raise ValueError(f"controller: {controller} reads a sensor joint {spec.name or 'the joint'} does not have")
        self.controller = PRESET_NAMES.index(controller)
        self.load_kg = 0.0
        self.latched_detail: str | None = None  # a Python driver's words for the trip it latched

    @property
    def inertia_kgm2(self) -> float:
        """What the samples record as the joint's inertia; read from the driver where it changes."""
        return float(self._inertia[0])

    def read_inertia(self) -> None:
        """The joint's inertia as its driver now has it (the model's J if it cannot tell)."""
        inertia = self.caps.inertia
        self._inertia[0] = inertia.inertia_kgm2 if inertia is not None else self.model.J

    def hold(self, angle_rad: float) -> None:
        """A new set-point: hold this angle (no torque reference)."""
        self.ref[:] = 0.0
        self.ref[R.ANGLE] = angle_rad

    def hold_here(self) -> None:
        """Hold where the joint is (0 while it reads no angle)."""
        self.hold(self.y[Y.ANGLE] if math.isfinite(self.y[Y.ANGLE]) else 0.0)

    def preset_gains(self, name: str, payload: npt.NDArray[np.float64] | None) -> Vec:
        """A copy of this joint's gains of preset `name` with a payload's masked overrides on top."""
        g = self.gains[name].copy()
        if payload is not None:
            apply_gains(g, payload)
        return g

    def lacks_sensors(self, law: Law, g: Vec) -> bool:
        """Whether `law` with the gains `g` reads a sensor this joint does not have."""
        return not set(sensors_read(law, g)) <= self.sensors

    def switch(self, idx: int, payload: npt.NDArray[np.float64] | None) -> None:
        """Bumpless switch (or retune) to preset idx, optionally with gain overrides."""
        name = PRESET_NAMES[idx]
        self.g[:] = self.preset_gains(name, payload)
        if self.cs[C.LAW] == Law.OFF:  # taking over from the safe state: hold where it is
            self.hold_here()
        bumpless(self.cs, int(PRESETS[name].law), self.g, self.m, self.y, self.ref)
        self.controller = idx


__all__ = ["JointSpec", "LiveJoint", "RigArrays", "rig_arrays"]
