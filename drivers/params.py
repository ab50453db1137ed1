"""The joint's physical description as identified in the paper (sections 2 and 3).

One pydantic model holds the numbers every layer agrees on: the simulator builds its
plant to match them, the model-based controller and the analysis use them as the
controller-side model. Units are SI except pressure, which is in kg/cm² as in the paper.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, Strict
from pydantic_core import PydanticCustomError

from drivers.units import PARAM_UNITS

KGCM2_TO_PA = 98066.5
"""One kg/cm² (technical atmosphere) in pascal."""

DP_LIMIT_KGCM2 = 2.0
"""The hard ceiling of the Δp command, kg/cm²: the valves' range (the paper's ±2). No model's
dp_max exceeds it, and the testbed driver clips every command to it."""

Real = Annotated[float, Strict()]
"""A number: an int or a float, never a bool or a text (pydantic's lax mode takes `true` as 1.0)."""


def _not_bool(value: Any) -> Any:
    if isinstance(value, bool | str | bytes):
        raise PydanticCustomError("int_type", "Input should be a valid integer")
    return value


Count = Annotated[int, BeforeValidator(_not_bool)]
"""A whole number: 8000 or 8000.0, never `true` or "8000" (a swept axis gives floats)."""


def unit_schema(schema: dict[str, Any]) -> None:
    """A parameter model's JSON schema with each property's `x-unit` from PARAM_UNITS (pydantic's
    json_schema_extra hook), so the OpenAPI states the units the panel shows."""
    for name, prop in schema.get("properties", {}).items():
        if name in PARAM_UNITS:
            prop["x-unit"] = PARAM_UNITS[name]


class JointParams(BaseModel):
    """Actuator (eq. 3), pressure control unit (eq. 4) and joint (eq. 5) parameters.

    The keys are the project's canonical ones (CLI, run files, REST API); their units, PARAM_UNITS.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, json_schema_extra=unit_schema)

    # Every field finite and bounded (a physically sensible range), so an analysis or a
    # simulation of any valid model has numbers to work with: 1e300 is refused here, by name.
    A: Real = Field(-23450.0, ge=-1e6, lt=0,
                    description="Actuator stiffness coefficient of eq. 3, N/m (negative: restoring).")  # fmt: skip
    B: Real = Field(174.2, ge=0.01, le=1e4, description="Actuator pressure gain of eq. 3, N/(kg/cm²).")
    C: Real = Field(0.0026, ge=0, le=10.0, description="Cubic damping of eq. 3, N·m·s³/rad³ (opposes motion).")
    D: Real = Field(0.14, ge=0, le=100.0, description="Linear damping of eq. 3, N·m·s/rad (opposes motion).")
    r: Real = Field(0.019, ge=1e-3, le=0.5, description="Chain wheel radius, m.")
    J: Real = Field(0.0085, ge=1e-5, le=10.0, description="Moment of inertia about the joint axis, kg·m² (bar only).")
    T_C: Real = Field(0.17, ge=1e-3, le=10.0, description="Pressure control unit time constant of eq. 4, s.")
    K_C: Real = Field(1.0, ge=0.01, le=100.0, description="Pressure control unit gain of eq. 4.")
    p0: Real = Field(3.0, ge=0.1, le=10.0, description="Co-contraction (initial) pressure of both muscles, kg/cm².")
    dp_max: Real = Field(DP_LIMIT_KGCM2, ge=0.01, le=DP_LIMIT_KGCM2,
                         description="Δp command limit, kg/cm²: at most the valves' range, ±2.")  # fmt: skip
    l_max: Real = Field(0.210, ge=0.01, le=2.0, description="Muscle length at zero contraction, m.")
    pretension: Real = Field(0.15, ge=0.01, le=0.99,
                             description="Contraction ratio at rest (l_0 = (1 - pretension) l_max).")  # fmt: skip
    max_contraction: Real = Field(0.30, ge=0.01, le=0.99, description="Maximum contraction ratio of a muscle.")

    @property
    def stiffness_nm_per_rad(self) -> float:
        """A r²: the actuator's angle coefficient in eq. 3, N·m/rad (negative)."""
        return self.A * self.r**2

    @property
    def torque_gain_nm_per_kgcm2(self) -> float:
        """B r: the actuator's Δp coefficient in eq. 3, N·m per kg/cm²."""
        return self.B * self.r

    @property
    def angle_limit_rad(self) -> float:
        """Joint limit where one muscle reaches zero and the other maximum contraction.

        With l = l_0 ± r φ, the contraction ε = pretension ∓ r φ / l_max must stay within
        [0, max_contraction]; the nearer bound sets the limit.
        """
        span = min(self.pretension, self.max_contraction - self.pretension)
        return span * self.l_max / self.r

    @property
    def T_J_s(self) -> float:
        """Time constant of the joint's second-order form (eq. 7): √(−J / (A r²))."""
        return math.sqrt(-self.J / self.stiffness_nm_per_rad)

    @property
    def zeta(self) -> float:
        """Damping ratio of eq. 7 with the damping opposing motion (NOTES.md item 1)."""
        return self.D / (2.0 * -self.stiffness_nm_per_rad * self.T_J_s)

    @property
    def K_J(self) -> float:
        """Static gain of eq. 8, rad per kg/cm²: −B / (A r)."""
        return -self.B / (self.A * self.r)
