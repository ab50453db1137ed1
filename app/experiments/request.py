"""What a client asks the live loop to run: one model for POST /api/experiments and a campaign's items.

Every request model refuses unknown fields and non-finite numbers (`1e400` parses as inf).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool

from app.control.gains import PRESETS
from app.experiments.plans import Plan
from app.units import annotate_properties
from drivers.params import Real


class StrictIn(BaseModel):
    """Every request: unknown fields refused, numbers finite (`1e400` parses as inf: refused)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra=annotate_properties)


if TYPE_CHECKING:  # a preset's name is text to the type checker; at run time the schema lists them
    ControllerName = str
else:
    ControllerName = Literal[tuple(PRESETS)]

GainIn = Real | Annotated[str, Field(max_length=32)]
"""A gain as a client sends it: a number (never a bool), or a text (the torque loop's feedback).

Finite (every request model refuses inf and NaN); each key's range is its gains model's
(app.control.gains), checked with the preset so the 422 names the key and its bounds.
"""

Gains = Annotated[dict[str, GainIn], Field(max_length=32, description="Gains by key (Kp, Ki, Kd, Kp_pos, ...).")]
FORCE_DESCRIPTION = "Apply even if the stability analysis calls the gains unstable (or finds no verdict)."


class ExperimentCreate(StrictIn):
    plan: Plan = Field(description='A plan: {"kind": "step" | "sine" | "load" | ...} and its fields.')
    controller: ControllerName = Field(
        description="The preset that runs it (required: an experiment never picks its own).",
        json_schema_extra={"x-preferred": "pi-mbpi"},  # what an interface proposes: the paper's proposal
    )
    gains: Gains | None = None
    force: StrictBool = Field(False, description=FORCE_DESCRIPTION)
