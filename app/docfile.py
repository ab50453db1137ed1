"""A document file read strictly: YAML (1.2's booleans) or JSON, keys unique, size capped.

Campaign files and rig descriptions are read through here, so that a repeated key, a `yes`
that YAML 1.1 would read as true, a binary or an oversized file are each one line naming the
file, whoever reads it.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any


@cache
def yaml_loader() -> type:
    """YAML's safe loader with 1.2's booleans: only true/false are, so `controller: off` is the
    preset "off", not False (YAML 1.1 reads on/off/yes/no as booleans); and unique keys."""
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


@dataclass(frozen=True)
class DocKind:
    """What a document is, for its one-line refusals."""

    max_bytes: int
    too_big: str  # after "larger than N kB; ", e.g. "a campaign is a short list"
    shape: str  # what the top level must be, e.g. "a campaign is a mapping with name and items"


def parse_text(text: str, source: str, kind: DocKind, json_only: bool = False) -> dict[str, Any]:
    """A document's text (YAML, of which JSON is a part) as a mapping; ValueError as one line
    prefixed with `source` (the file's name)."""
    import yaml

    if len(text.encode("utf-8")) > kind.max_bytes:
        raise ValueError(f"{source}: larger than {kind.max_bytes // 1000} kB; {kind.too_big}")
    try:
        doc = json.loads(text, object_pairs_hook=_unique_keys) if json_only else yaml.load(text, Loader=yaml_loader())
    except _RepeatedKeyError as exc:
        raise ValueError(f"{source}: not valid JSON: {exc}") from None
    except (yaml.YAMLError, ValueError) as exc:
        where = getattr(exc, "problem_mark", None)
        at = f" at line {where.line + 1}" if where is not None else ""
        problem = getattr(exc, "problem", None)
        why = f": {problem}" if isinstance(problem, str) and "twice" in problem else ""
        raise ValueError(f"{source}: not valid {'JSON' if json_only else 'YAML'}{at}{why}") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{source}: {kind.shape} (got {type(doc).__name__})")
    return doc


def read_file(path: str | Path, kind: DocKind) -> dict[str, Any]:
    """A YAML or JSON file (by its suffix) as a mapping; ValueError naming the file's problem."""
    p = Path(path)
    try:
        if p.stat().st_size > kind.max_bytes:
            raise ValueError(f"{p}: larger than {kind.max_bytes // 1000} kB; {kind.too_big}")
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"{p}: cannot be read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{p}: not UTF-8 text") from None
    return parse_text(text, str(p), kind, json_only=p.suffix.lower() == ".json")
