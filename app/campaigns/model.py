"""A campaign: a named list of experiments run in order, unattended, each item repeated.

An item is what POST /api/experiments takes (plan, controller, gains, force) plus how often to
run it, where the joint rests before it and how long it settles there. A campaign file is YAML
or JSON of that shape; `load_campaign` refuses a bad one whole with one line naming the item
and the field (items are numbered from 0, as `items.1.plan.duration_s`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from pydantic import Field, StrictBool, ValidationError, field_validator, model_validator

from app.docfile import DocKind, parse_text, read_file
from app.errors import validation_message
from app.experiments.plans import PLAN_KINDS, check_plan_controller, runs_controller
from app.experiments.request import ExperimentCreate, StrictIn
from drivers.params import Real

NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9 ._-]{0,63}$"
MAX_ENTRIES = 10_000
"""Runs one campaign may queue (items × repeats): a week of 60 s runs."""
MAX_FILE_BYTES = 1_000_000


class CampaignItem(ExperimentCreate):
    """One experiment of a campaign, run `repeat` times, each from `rest_rad` after `settle_s` there."""

    repeat: int = Field(1, ge=1, le=1000, strict=True, description="How many runs of this item.")
    settle_s: Real = Field(2.0, ge=0.0, le=600.0, description="Time at rest_rad before each run, s.")
    rest_rad: Real = Field(0.0, ge=-math.pi, le=math.pi, description="The set-point to settle at before each run.")
    joint: str | None = Field(None, pattern=r"^[a-z][a-z0-9_-]{0,31}$",
                              description="The live rig's joint it runs on, the others holding (null: its first; "
                                          "a path naming its joints: its first of them).")  # fmt: skip

    @model_validator(mode="after")
    def _controller_runs_plan(self) -> CampaignItem:
        check_plan_controller(self.plan, self.controller, live=True)
        if self.gains and not runs_controller(self.plan):
            raise ValueError(f"gains: {self.plan.kind} runs no controller; it takes none")
        return self


class Campaign(StrictIn):
    """A named list of items, queued as one (items × repeats entries, in order)."""

    name: str = Field(pattern=NAME_PATTERN, description="Letters, digits, space . _ -; at most 64.")
    items: list[CampaignItem] = Field(min_length=1, max_length=1000)
    requeue_interrupted: StrictBool = Field(
        False, description="Run again an item a restart of the whole rig interrupted (its aborted run is kept)."
    )

    @field_validator("items")
    @classmethod
    def _not_too_many(cls, items: list[CampaignItem]) -> list[CampaignItem]:
        total = sum(i.repeat for i in items)
        if total > MAX_ENTRIES:
            raise ValueError(f"at most {MAX_ENTRIES} runs (items × repeat) in one campaign (got {total})")
        return items


def parse_campaign(doc: Any) -> Campaign:
    """A campaign from a parsed document; ValueError as one line naming the item and field."""
    try:
        return Campaign.model_validate(doc)
    except ValidationError as exc:
        raise ValueError(validation_message(exc, tags=PLAN_KINDS)) from None


CAMPAIGN_FILE = DocKind(max_bytes=MAX_FILE_BYTES, too_big="a campaign is a short list",
                        shape="a campaign is a mapping with name and items")  # fmt: skip


def parse_campaign_text(text: str, source: str = "campaign", json_only: bool = False) -> Campaign:
    """A campaign from a file's text (YAML, of which JSON is a part); ValueError as one line, the
    file's problems prefixed with `source` (its name), the fields' with items.N.field."""
    return parse_campaign(parse_text(text, source, CAMPAIGN_FILE, json_only))


def load_campaign(path: str | Path) -> Campaign:
    """A campaign from a YAML or JSON file; ValueError naming the file's problem."""
    return parse_campaign(read_file(path, CAMPAIGN_FILE))
