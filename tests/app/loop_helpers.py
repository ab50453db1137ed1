"""A minimal Python control loop over the hardware Protocol, as the real-time loop runs it.

read → measurement → tick → write, one 2 kHz period at a time, with the compiled laws the
headless engine uses; tests use it to switch controllers and retune mid-run.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from app.control.compiled import tick
from app.control.frames import frame_to_meas
from app.control.gains import model_vector, resolve
from app.control.layout import N_MEAS, N_REF, C, Law
from app.control.state import new_cstate, rest_measurement, switch
from drivers.params import JointParams
from drivers.protocol import Hardware, new_sensor_frame

DT = 1.0 / 2000.0
Vec = npt.NDArray[np.float64]


class Loop:
    """Drives a Hardware with one controller state; the reference comes from a callable."""

    def __init__(self, hw: Hardware, controller: str = "off", model: JointParams | None = None) -> None:
        self.hw = hw
        self.m = model_vector(model or JointParams())
        self.cs = new_cstate()
        self.frame = new_sensor_frame()
        self.y = np.zeros(N_MEAS)
        self.ref = np.zeros(N_REF)
        self.t = 0.0
        hw.configure()
        hw.activate()
        self.y = rest_measurement()  # as the headless engine starts: at rest, nothing read yet
        self.g = np.zeros(1)
        self.use(controller)

    def _read(self) -> None:
        self.hw.read(self.t, DT, self.frame)
        frame_to_meas(self.frame, self.m, self.y)

    def use(self, controller: str, gains: dict[str, float] | None = None, law: Law | None = None) -> None:
        """Bumpless switch (or retune) to a preset with optional gain overrides."""
        spec, g = resolve(controller, gains)
        self.g = g.to_vector()
        switch(self.cs, law if law is not None else spec.law, self.g, self.m, self.y, self.ref)

    def step(self, ref_fn: Callable[[float, Vec], None] | None = None) -> float:
        """One tick; returns the Δp command sent."""
        self._read()
        if ref_fn is not None:
            ref_fn(self.t, self.ref)
        dp = tick(self.cs, self.g, self.m, self.y, self.ref, self.t, DT)
        self.hw.write(self.t, DT, dp)
        self.t += DT
        return dp

    def run(self, seconds: float, ref_fn: Callable[[float, Vec], None] | None = None) -> Vec:
        """Run for `seconds`; returns the Δp commands."""
        return np.array([self.step(ref_fn) for _ in range(round(seconds / DT))])

    @property
    def dp(self) -> float:
        return float(self.cs[C.DP])
