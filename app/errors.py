"""Errors every layer may raise for bad input, so every interface answers them the same way.

A `UsageError` is the user's mistake (a value out of range, a name that does not exist, a
segment another process holds): the CLI prints its message as one line and exits with status 2,
the server answers 4xx. Its message names the field (or the resource) and what is allowed.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Mapping, Sequence
from pathlib import PurePath
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pydantic import ValidationError


class UsageError(ValueError):
    """Bad input from the user: reported in one line (exit status 2, or a 4xx), nothing changed."""


def one_line(exc: BaseException) -> str:
    """An exception's message as one line (pydantic's and numpy's may take several)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def json_safe(value: Any) -> Any:
    """value as json.dumps(allow_nan=False) takes it: NaN and infinities become null.

    JSON has neither (an analysis's infinite margin, a metric never reached); numpy scalars and
    arrays become numbers and lists, keys and paths text, anything else its text. The one
    sanitizer of the CLI's output, the server's responses and its 422 bodies.
    """
    if value is None or isinstance(value, bool | str | int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, PurePath):
        return str(value)
    tolist = getattr(value, "tolist", None)  # numpy scalars and arrays, without importing numpy
    if callable(tolist):
        return json_safe(tolist())
    return str(value)


# -- pydantic's errors as one line ----------------------------------------------------------
# Every interface reports a ValidationError through these, so a message never echoes what
# JSON cannot carry (inf, NaN from `1e400`) nor a wall of nested input.

_TYPE_LABELS = frozenset({"float", "int", "str", "bool", "none", "bytes", "list", "dict", "tuple"})
_MAX_ECHO_CHARS = 40


def _is_union_label(part: object, tags: Collection[str]) -> bool:
    """A loc part that names a union member ('float', "literal['model','sensors']", a plan's kind)."""
    return isinstance(part, str) and (part in tags or part in _TYPE_LABELS or "[" in part)


def field_path(loc: Iterable[int | str], tags: Collection[str] = (), skip: Collection[str] = ()) -> str:
    """A pydantic error location as a dotted field name, without the union members' labels.

    `tags` are a tagged union's tag values (a plan's kind); `skip` are loc parts that only say
    where the value came from (FastAPI's "body", "query", "path").
    """
    return ".".join(field_name(p) for p in loc if p not in skip and not _is_union_label(p, tags))


def field_name(part: int | str) -> str:
    """A loc part as text on one line: a client's key may be empty, long or hold a newline."""
    text = str(part)
    if not text or not text.isprintable() or ":" in text or text != text.strip():
        text = repr(text)  # quoted: an empty, blank or ":" key would read as no field at all
    return text if len(text) <= _MAX_ECHO_CHARS else text[: _MAX_ECHO_CHARS - 1] + "…"


def safe_echo(value: object) -> str | None:
    """repr of an input worth echoing (a finite number, a short text), else None.

    Never a non-finite float (a 422 body must stay valid JSON), never a long or nested value.
    """
    if value is None or isinstance(value, bool):
        return repr(value)
    if isinstance(value, int):
        return repr(value) if abs(value) < 10**15 else None
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else None
    if isinstance(value, str) and len(value) <= _MAX_ECHO_CHARS:
        return repr(value)
    return None


def error_line(errors: Sequence[Mapping[str, Any]], tags: Collection[str] = (), skip: Collection[str] = ()) -> str:
    """One line naming the first bad field and what is allowed (and the value, when safe to echo).

    `errors` as pydantic's ValidationError.errors() (or FastAPI's RequestValidationError) give them.
    """
    if not errors:
        return "invalid value"
    err = errors[0]
    loc = tuple(err.get("loc", ()))
    named = field_path(loc, tags, skip)
    msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")  # a validator's own words
    if not named and err.get("type") == "value_error":  # a check across fields names its own field
        return msg
    field = named or (str(loc[0]) if loc else "value")
    got = safe_echo(err.get("input"))
    return f"{field}: {msg}" + (f" (got {got})" if got is not None else "")


def validation_message(exc: ValidationError, tags: Collection[str] = (), skip: Collection[str] = ()) -> str:
    """A ValidationError as one line: error_line of its first error."""
    return error_line(exc.errors(), tags, skip)
