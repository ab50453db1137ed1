"""A fault-injecting hardware: the simulator with scheduled sensor and link failures.

For the tests of everything that must react to bad hardware (the supervisor's trips, the
controller's NaN guard): NaN readings, a frozen encoder, missing reads, driver errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.protocol import FaultKind, S, SensorFrame, Status
from drivers.sim.driver import SimHardware
from drivers.sim.params import PlantParams

# The members as module globals: read() and write() look up no enum attribute (~0.07 µs each).
_ERROR, _NO_DATA = Status.ERROR, Status.NO_DATA


@dataclass
class FaultSchedule:
    """When each fault starts (simulated seconds; None: never)."""

    nan_at_s: float | None = None  # every sensor reads NaN
    nan_channel: int | None = None  # ...or only this frame entry (an S member)
    freeze_encoder_at_s: float | None = None  # the encoder keeps its last value
    missing_reads_at_s: float | None = None  # read() returns NO_DATA and leaves the frame
    missing_reads_for_s: float = math.inf  # how long reads stay missing
    error_at_s: float | None = None  # read() and write() return ERROR
    error_kind: FaultKind = FaultKind.DEVICE  # ...and report it as this kind (LINK_TIMEOUT: as a link that timed out)
    encoder_jump_at_s: float | None = None  # the encoder reading jumps by encoder_jump_rad
    encoder_jump_rad: float = 0.3
    pressure_step_at_s: float | None = None  # muscle 1's sensor reads pressure_step_kgcm2 higher
    pressure_step_kgcm2: float = 3.0


def _due(at: float | None, t_s: float) -> bool:
    return at is not None and t_s >= at


class MockHardware(SimHardware):
    """SimHardware with a FaultSchedule applied to what the loop sees; it reports each ERROR's kind."""

    name = "mock"

    def __init__(self, faults: FaultSchedule | None = None, params: PlantParams | None = None, seed: int = 0) -> None:
        super().__init__(params, seed)
        self.faults = faults or FaultSchedule()
        self._frozen_angle: float | None = None
        self.reads_missed = 0
        self._fault_kind = FaultKind.NONE

    @property
    def fault_kind(self) -> FaultKind:
        """The kind of the last ERROR: the schedule's error_kind, or DEVICE for the simulator's own."""
        return self._fault_kind

    def read(self, t_s: float, period_s: float, out: SensorFrame) -> Status:
        f = self.faults
        if _due(f.error_at_s, t_s):
            self._fault_kind = f.error_kind
            return _ERROR
        if _due(f.missing_reads_at_s, t_s) and t_s < (f.missing_reads_at_s or 0.0) + f.missing_reads_for_s:
            self.reads_missed += 1
            return _NO_DATA
        status = super().read(t_s, period_s, out)
        if status == _ERROR:
            self._fault_kind = FaultKind.DEVICE
        if _due(f.freeze_encoder_at_s, t_s):
            if self._frozen_angle is None:
                self._frozen_angle = float(out[S.ANGLE])
            out[S.ANGLE] = self._frozen_angle
        if _due(f.encoder_jump_at_s, t_s):
            out[S.ANGLE] += f.encoder_jump_rad
        if _due(f.pressure_step_at_s, t_s):
            out[S.P1] += f.pressure_step_kgcm2
        if _due(f.nan_at_s, t_s):
            channels = (f.nan_channel,) if f.nan_channel is not None else (S.ANGLE, S.P1, S.P2, S.F1, S.F2)
            for ch in channels:
                out[ch] = math.nan
        return status

    def write(self, t_s: float, period_s: float, dp_cmd_kgcm2: float) -> Status:
        if _due(self.faults.error_at_s, t_s):
            self._fault_kind = self.faults.error_kind
            return _ERROR
        status = super().write(t_s, period_s, dp_cmd_kgcm2)
        if status == _ERROR:
            self._fault_kind = FaultKind.DEVICE
        return status
