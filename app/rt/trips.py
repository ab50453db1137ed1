"""A latched trip in words: what tripped, at what threshold, and how to clear it.

The loop describes each trip once, at its next 10 Hz service, and publishes it (shm.DOC_TRIP)
beside the fault code and time the compiled tick latched: the state, the events, the audit, the
logs and every refusal "tripped" then say the same thing. The thresholds are the supervisor's
and the tick's own (app/rt/safety.py, app/control/compiled.py), read from the vectors they check.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import numpy.typing as npt

from app.control.layout import FAULT_NAMES, Fault, M
from app.rt.safety import Q

HOW_TO_RESET = "reset with `softarm reset`, the panel's Reset or POST /api/reset"
"""Where an operator clears a latched trip (said by every refusal of a tripped loop)."""


def describe(
    fault: int,
    m: npt.NDArray[np.float64],
    supcfg: npt.NDArray[np.float64],
    driver_detail: str | None = None,
    simulated: bool = False,
) -> str:
    """What the check that latched `fault` saw, in a line with its threshold.

    `driver_detail` is the driver's own account of its last failure (ExplainsFaults), used for
    the trips a driver's ERROR causes; the simulator's only driver error is a non-finite command.
    """
    code = Fault(fault) if fault in Fault._value2member_map_ else None
    if code is Fault.SENSOR_NAN:
        return "a sensor value (angle, velocity or a pressure) was NaN or infinite"
    if code is Fault.ANGLE_LIMIT:
        return f"the joint went past ±{m[M.PHIMAX]:.3f} rad (its limits less the margin)"
    if code is Fault.BAD_REFERENCE:
        return "the reference was NaN or infinite"
    if code is Fault.ESTOP:
        return "an emergency stop was commanded (the audit log says by whom)"
    if code is Fault.DRIVER:
        if driver_detail:
            return f"the driver reported an error: {driver_detail}"
        if simulated:
            return "the commanded Δp was not finite (the simulated valves were sent 0)"
        return "the driver reported an error on a read or a write"
    if code is Fault.SENSOR_TIMEOUT:
        if driver_detail:
            return driver_detail
        return f"no new sensor reading for more than {supcfg[Q.TIMEOUT_S] * 1e3:g} ms"
    if code is Fault.FROZEN_ENCODER:
        return (f"the encoder did not change for {supcfg[Q.FREEZE_S]:g} s while the measured Δp moved by more than "
                f"{supcfg[Q.FREEZE_DP]:g} kg/cm²")  # fmt: skip
    if code is Fault.ENCODER_JUMP:
        return f"the encoder moved more than {supcfg[Q.JUMP_RAD]:g} rad in one tick"
    if code is Fault.PRESSURE_RATE:
        return f"a muscle pressure changed faster than {supcfg[Q.PRATE_MAX]:g} (kg/cm²)/s"
    if code is Fault.PRESSURE_RANGE:
        return (f"a muscle pressure left {supcfg[Q.P_MIN]:g}–{supcfg[Q.P_MAX]:g} kg/cm², or the measured |Δp| "
                f"exceeded {supcfg[Q.DP_MAX]:g} kg/cm²")  # fmt: skip
    return f"fault {fault}"


def encode(fault: int, t_s: float, detail: str) -> bytes:
    """The published document: the trip it describes (cause and time) and the words."""
    return json.dumps({"fault": int(fault), "t_s": float(t_s), "detail": detail}).encode()


def decode(text: str, fault: int, t_s: float) -> str | None:
    """The published detail when it describes this trip (fault and time), else None (not yet
    described, or an older trip's)."""
    try:
        doc: Any = json.loads(text) if text else None
    except ValueError:
        return None
    if not isinstance(doc, dict) or doc.get("fault") != int(fault):
        return None
    t = doc.get("t_s")
    if not isinstance(t, int | float) or not math.isclose(float(t), float(t_s), abs_tol=1e-9):
        return None
    detail = doc.get("detail")
    return detail if isinstance(detail, str) else None


def sentence(fault: int, t_s: float, detail: str | None) -> str:
    """The trip as one clause: 'driver-error at 12.345 s: the driver reported ...'."""
    name = FAULT_NAMES.get(Fault(fault), f"fault {fault}") if fault in Fault._value2member_map_ else f"fault {fault}"
    return f"{name} at {t_s:.3f} s" + (f": {detail}" if detail else "")
