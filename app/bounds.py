"""A numeric field's range, read from pydantic's constraints in one place.

The loop's gain check (app.rt.commands.gain_bounds), the settings' one-line refusal, the CLI's
number options (app.cli.common.Number) and the tests' strategies all take a range from here, so
what is checked and what is said to be allowed cannot drift apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # light to import: the CLI's number options are Bounds, built before any model
    from pydantic.fields import FieldInfo


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


@dataclass(frozen=True)
class Bounds:
    """low ≤ x ≤ high (or < where open); None: no bound on that side."""

    low: float | None = None
    high: float | None = None
    integer: bool = False
    low_open: bool = False
    high_open: bool = False

    def contains(self, value: float) -> bool:
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        return not (self.high is not None and (value >= self.high if self.high_open else value > self.high))

    @property
    def bounded(self) -> bool:
        return self.low is not None or self.high is not None

    def closed(self) -> tuple[float, float]:
        """The range as the closed interval of the floats it holds (−inf/inf where unbounded)."""
        low = -math.inf if self.low is None else math.nextafter(self.low, math.inf) if self.low_open else self.low
        high = math.inf if self.high is None else math.nextafter(self.high, -math.inf) if self.high_open else self.high
        return low, high

    def describe(self, unit: str = "", note: str = "") -> str:
        """What is allowed, e.g. 'an integer from 0 to 4294967295' or 'a number > 0 and ≤ 3600 s'."""
        if not self.bounded:
            return "an integer" if self.integer else "a finite number"
        kind = "an integer" if self.integer else "a number"
        unit = f" {unit}" if unit else ""
        note = f" ({note})" if note else ""
        if self.low is not None and self.high is not None and not (self.low_open or self.high_open):
            return f"{kind} from {_num(self.low)} to {_num(self.high)}{unit}{note}"
        parts = []
        if self.low is not None:
            parts.append(f"{'>' if self.low_open else '≥'} {_num(self.low)}")
        if self.high is not None:
            parts.append(f"{'<' if self.high_open else '≤'} {_num(self.high)}")
        return f"{kind} {' and '.join(parts)}{unit}{note}"


def field_bounds(info: FieldInfo) -> Bounds:
    """The range a pydantic field's ge/gt/le/lt constraints allow (the tightest of each side)."""
    from annotated_types import Ge, Gt, Le, Lt

    low: float | None = None
    high: float | None = None
    low_open = high_open = False
    for c in info.metadata:
        if isinstance(c, Ge | Gt):
            value, is_open = (float(c.ge), False) if isinstance(c, Ge) else (float(c.gt), True)  # type: ignore[arg-type]
            if low is None or value > low or (value == low and is_open):
                low, low_open = value, is_open
        elif isinstance(c, Le | Lt):
            value, is_open = (float(c.le), False) if isinstance(c, Le) else (float(c.lt), True)  # type: ignore[arg-type]
            if high is None or value < high or (value == high and is_open):
                high, high_open = value, is_open
    return Bounds(low, high, integer=info.annotation is int, low_open=low_open, high_open=high_open)
