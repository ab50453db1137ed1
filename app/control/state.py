"""Creating and switching the controller state from Python (the loop and the runner)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from app.control.compiled import bumpless
from app.control.layout import N_CSTATE, N_MEAS, N_REF, C, Law, R, Y

Vec = npt.NDArray[np.float64]


def new_cstate() -> Vec:
    """A controller at rest in the safe state, with no angle seen yet."""
    cs = np.zeros(N_CSTATE)
    cs[C.ANGLE_PREV] = np.nan
    cs[C.FAULT_T] = np.nan
    cs[C.LAW] = float(Law.OFF)
    return cs


def rest_measurement(angle_rad: float = 0.0) -> Vec:
    """The measurement of a joint at rest at co-contraction (no torque, Δp = 0)."""
    y = np.zeros(N_MEAS)
    y[Y.ANGLE] = angle_rad
    return y


def hold_reference(angle_rad: float = 0.0) -> Vec:
    """A reference that holds an angle still."""
    r = np.zeros(N_REF)
    r[R.ANGLE] = angle_rad
    return r


def switch(cs: Vec, law: Law, g: Vec, m: Vec, y: Vec, ref: Vec) -> None:
    """Bumpless switch to `law` with gains vector `g` at the current measurement."""
    bumpless(cs, int(law), g, m, y, ref)
