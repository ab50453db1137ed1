"""A campaign: a named list of experiments run in order, unattended, each item repeated.

An item is what POST /api/experiments takes (plan, controller, gains, force) plus how often to
run it, where the joint rests before it and how long it settles there. A campaign file is YAML
or JSON of that shape; `load_campaign` refuses a bad one whole with one line naming the item
and the field (items are numbered from 0, as `items.1.plan.duration_s`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from pydantic import Field, StrictBool, ValidationError, field_validator, model_validator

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


def _yaml_loader() -> type:
    """YAML's safe loader with 1.2's booleans: only true/false are, so `controller: off` is the
    preset "off", not False (YAML 1.1 reads on/off/yes/no as booleans)."""
    import re

    import yaml

    class Loader(yaml.SafeLoader):
        pass

    bool_tag = "tag:yaml.org,2002:bool"
    Loader.yaml_implicit_resolvers = {
        first: [(tag, rx) for tag, rx in resolvers if tag != bool_tag]
        for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
    }
    Loader.add_implicit_resolver(bool_tag, re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF"))

    def mapping(loader: yaml.SafeLoader, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        """A mapping whose keys are unique: a repeated key is the file's error, not the last one silently."""
        seen: set[Any] = set()
        for key_node, _ in node.value:
            key = loader.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"the key {key!r} is given twice", key_node.start_mark
                )
            seen.add(key)
        return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)

    Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, mapping)
    return Loader


class _RepeatedKeyError(Exception):
    """A JSON object gives one key twice (json keeps the last one silently)."""


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    seen: dict[str, Any] = {}
    for key, value in pairs:
        if key in seen:
            raise _RepeatedKeyError(f"the key {key!r} is given twice")
        seen[key] = value
    return seen


def parse_campaign_text(text: str, source: str = "campaign", json_only: bool = False) -> Campaign:
    """A campaign from a file's text (YAML, of which JSON is a part); ValueError as one line, the
    file's problems prefixed with `source` (its name), the fields' with items.N.field."""
    import yaml

    if len(text.encode("utf-8")) > MAX_FILE_BYTES:
        raise ValueError(f"{source}: larger than {MAX_FILE_BYTES // 1000} kB; a campaign is a short list")
    try:
        doc = json.loads(text, object_pairs_hook=_unique_keys) if json_only else yaml.load(text, Loader=_yaml_loader())
    except _RepeatedKeyError as exc:
        raise ValueError(f"{source}: not valid JSON: {exc}") from None
    except (yaml.YAMLError, ValueError) as exc:
        where = getattr(exc, "problem_mark", None)
        at = f" at line {where.line + 1}" if where is not None else ""
        problem = getattr(exc, "problem", None)
        why = f": {problem}" if isinstance(problem, str) and "twice" in problem else ""
        raise ValueError(f"{source}: not valid {'JSON' if json_only else 'YAML'}{at}{why}") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{source}: a campaign is a mapping with name and items (got {type(doc).__name__})")
    return parse_campaign(doc)


def load_campaign(path: str | Path) -> Campaign:
    """A campaign from a YAML or JSON file; ValueError naming the file's problem."""
    p = Path(path)
    try:
        if p.stat().st_size > MAX_FILE_BYTES:
            raise ValueError(f"{p}: larger than {MAX_FILE_BYTES // 1000} kB; a campaign is a short list")
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"{p}: cannot be read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{p}: not UTF-8 text") from None
    return parse_campaign_text(text, str(p), json_only=p.suffix.lower() == ".json")
