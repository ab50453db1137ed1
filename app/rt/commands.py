"""Commands from clients to the control loop: kinds, refusal reasons, and their encoding.

A command is one mailbox slot: its number, kind, up to seven scalar arguments and the joint it
addresses (a rig's; the first by default), a vector
payload (gains with a mask, or a plan's reference program) and a short text (a run id).
Clients validate with the same pydantic models as everywhere; the loop re-checks the
numbers cheaply (finite, within the gains' bounds) and answers applied or refused.
"""

from __future__ import annotations

import enum
import math
from functools import cache

import numpy as np
import numpy.typing as npt

from app.bounds import field_bounds
from app.control.laws import LAWS, encode_gain
from app.control.layout import GAIN_INDEX, N_GAINS


class Cmd(enum.IntEnum):
    """What a command asks for."""

    CONTROLLER = 1  # arg0 preset index; payload gains + mask: switch controller (bumpless)
    GAINS = 2  # arg0 preset index; payload gains + mask: retune (bumpless if active)
    SETPOINT = 3  # arg0 angle_rad
    TORQUE = 4  # arg0 torque_nm (torque mode)
    PLAN = 5  # arg0 preset index; payload program then gains + mask; text run id
    ABORT = 6  # abort the running plan
    LOAD = 7  # arg0 load_kg (0 detaches); simulator only
    ESTOP = 8
    RESET = 9
    RECORD = 10  # arg0 1 start / 0 stop free recording; text run id
    PLANT = 11  # arg0 T_C s, arg1 hysteresis N·m (NaN: unchanged); simulator only
    MODEL = 12  # text {"model": JointParams, "calibration": id or null}: the controller-side model


class Reason(enum.IntEnum):
    """Why a command was refused (0 when applied)."""

    NONE = 0
    UNKNOWN_COMMAND = 1
    TRIPPED = 2
    INVALID_VALUE = 3
    NOT_SIMULATOR = 4
    PLAN_RUNNING = 5
    NO_PLAN = 6
    OUT_OF_LIMITS = 7
    NO_TORQUE_LOOP = 8
    UNKNOWN_CONTROLLER = 9
    MODEL_IN_USE = 10
    UNKNOWN_JOINT = 11
    NO_SENSOR = 12


REASON_TEXT: dict[Reason, str] = {
    Reason.NONE: "",
    Reason.UNKNOWN_COMMAND: "unknown command",
    Reason.TRIPPED: "tripped",  # the client adds which trip and how to reset (ControlClient.reason_text)
    Reason.INVALID_VALUE: "invalid value",
    Reason.NOT_SIMULATOR: "only on the simulator",
    Reason.PLAN_RUNNING: "a plan is running",
    Reason.NO_PLAN: "no plan is running",
    Reason.OUT_OF_LIMITS: "outside the joint limits",
    Reason.NO_TORQUE_LOOP: "this controller has no torque loop",
    Reason.UNKNOWN_CONTROLLER: "unknown controller",
    Reason.MODEL_IN_USE: "the active controller runs on the model: switch to off or a PID first",
    Reason.UNKNOWN_JOINT: "no such joint in this rig",
    Reason.NO_SENSOR: "this controller reads a sensor the joint does not have (its rig's sensors)",
}


def pack_gains(gains: dict[str, float], out: npt.NDArray[np.float64]) -> None:
    """Gains by name into a (values, mask) pair of N_GAINS each, as the payload carries them."""
    out[: 2 * N_GAINS] = 0.0
    for key, value in gains.items():
        i = GAIN_INDEX[key]
        out[i] = encode_gain(key, value)
        out[N_GAINS + i] = 1.0


@cache
def gain_bounds() -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """Per gain index: lowest and highest allowed value and whether the bound is strict.

    Taken from the pydantic models' field constraints, so the loop's check and the
    clients' validation cannot disagree.
    """
    lo = np.full(N_GAINS, -math.inf)
    hi = np.full(N_GAINS, math.inf)
    strict_lo = np.zeros(N_GAINS, dtype=bool)
    for model in (s.gains for s in LAWS.values()):
        for name, field in model.model_fields.items():
            i = GAIN_INDEX[name]
            if name == "feedback":
                lo[i], hi[i] = 0.0, 1.0
                continue
            b = field_bounds(field)
            if b.low is not None and (b.low > lo[i] or (b.low == lo[i] and b.low_open)):
                lo[i], strict_lo[i] = b.low, b.low_open
            if b.high is not None:
                hi[i] = min(hi[i], b.high)
    return lo, hi, strict_lo


def gains_ok(payload: npt.NDArray[np.float64]) -> bool:
    """Every masked gain finite and within its bounds."""
    values, mask = payload[:N_GAINS], payload[N_GAINS : 2 * N_GAINS] != 0.0
    lo, hi, strict = gain_bounds()
    v = values[mask]
    if not np.all(np.isfinite(v)):
        return False
    low_ok = np.where(strict[mask], v > lo[mask], v >= lo[mask])
    return bool(np.all(low_ok) and np.all(v <= hi[mask]))


def apply_gains(g: npt.NDArray[np.float64], payload: npt.NDArray[np.float64]) -> None:
    """Overwrite the masked entries of a gains vector."""
    mask = payload[N_GAINS : 2 * N_GAINS] != 0.0
    g[mask] = payload[:N_GAINS][mask]
