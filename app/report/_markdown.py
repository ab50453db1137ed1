"""Markdown helpers for the report: number formatting, pipe tables and images."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from app.paper import PaperNumber

NONE = "—"


def num(value: float | None, digits: int = 3) -> str:
    """`value` to `digits` significant figures (more for large integers parts); None, NaN as —."""
    if value is None:
        return NONE
    v = float(value)
    if not math.isfinite(v):
        return NONE
    if v == 0.0:
        return "0"
    magnitude = math.floor(math.log10(abs(v)))
    if magnitude >= 6 or magnitude <= -5:
        return f"{v:.{digits - 1}e}"
    return f"{v:.{max(digits, magnitude + 1)}g}"


def deg(value_rad: float | None, digits: int = 3) -> str:
    """An angle in rad shown in degrees."""
    return NONE if value_rad is None else num(math.degrees(value_rad), digits)


def pct(fraction: float | None, digits: int = 3) -> str:
    """A fraction shown in percent."""
    return NONE if fraction is None else num(100.0 * fraction, digits)


def yes_no(flag: bool) -> str:
    return "yes" if flag else "**no**"


def printed(n: PaperNumber) -> str:
    """A paper number as the paper prints it, or — where it prints none (NOTES.md derives it)."""
    return n.printed if n.printed is not None else NONE


def recomputed(n: PaperNumber) -> str:
    """NOTES.md's recomputation of a paper number, or — where it has none."""
    return n.recomputed if n.recomputed is not None else NONE


def value_range(values: Sequence[float | None]) -> str:
    """'min–max' of the values that are there; — if none is."""
    valid = [v for v in values if v is not None]
    return f"{num(min(valid))}–{num(max(valid))}" if valid else NONE


def delta(before: float | None, after: float | None) -> str:
    """The signed change after − before to 3 significant figures; — if either is missing."""
    return NONE if before is None or after is None else f"{after - before:+.3g}"


def image(path: Path, caption: str) -> str:
    """An image (relative to the report, so beside it) with its caption in italics below."""
    return f"![{caption}]({path.name})\n\n*{caption}*"


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub-flavoured markdown table; `|` inside cells is escaped."""

    def cell(text: str) -> str:
        return str(text).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)
