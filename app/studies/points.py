"""Sweep axes (`KEY=START:STOP:N`, `KEY=a,b,c`) and the points they span (grid or random).

A key is a gain of the controller (Kp_pos, Ki_tau, ...), a simulator parameter (J, T_C, A, B,
hysteresis, ...: the plant changes, the controller's model stays nominal, so this is model
mismatch), `load_kg`, or `seed`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.control.gains import PRESETS
from app.studies.choices import MAX_POINTS
from drivers.sim.params import PlantParams

EXTRA_KEYS = ("load_kg", "seed")


@dataclass(frozen=True)
class Axis:
    """One swept key and its values."""

    key: str
    values: tuple[float, ...]
    span: tuple[float, float] | None = None  # START, STOP as given (a range even with N = 1)

    @property
    def low(self) -> float:
        """The range's low end: what --random samples from (START:STOP:1 is a grid of one value,
        START, but the range START to STOP for random samples)."""
        return min(self.span) if self.span is not None else min(self.values)

    @property
    def high(self) -> float:
        return max(self.span) if self.span is not None else max(self.values)


def check_controller(controller: str) -> None:
    """ValueError naming an unknown controller and the allowed ones."""
    if controller not in PRESETS:
        raise ValueError(f"controller: unknown {controller!r}; allowed: {', '.join(PRESETS)}")


def key_kind(controller: str, key: str) -> str:
    """'gain', 'plant' or 'extra'; ValueError naming the key and what is allowed."""
    check_controller(controller)
    gains = PRESETS[controller].gains_model.model_fields
    if key in gains:
        return "gain"
    if key in PlantParams.model_fields:
        return "plant"
    if key in EXTRA_KEYS:
        return "extra"
    allowed = [*gains, *PlantParams.model_fields, *EXTRA_KEYS]
    raise ValueError(f"grid: unknown key {key!r} for {controller}; allowed: {', '.join(allowed)}")


def parse_axis(text: str, controller: str) -> Axis:
    """`KEY=START:STOP:N` (N evenly spaced values, ends included) or `KEY=a,b,c`."""
    key, sep, spec = text.partition("=")
    key = key.strip()
    if not sep or not key or not spec:
        raise ValueError(f"grid: {text!r}: expected KEY=START:STOP:N or KEY=a,b,c")
    key_kind(controller, key)
    try:
        if ":" in spec:
            parts = spec.split(":")
            if len(parts) != 3:
                raise ValueError
            start, stop, n = float(parts[0]), float(parts[1]), int(parts[2])
            if not (math.isfinite(start) and math.isfinite(stop)):
                raise ValueError(f"grid: {key}: values must be finite")
            if n < 1 or n > MAX_POINTS:
                raise ValueError(f"grid: {key}: N must lie within 1–{MAX_POINTS} (got {n})")
            values = tuple(float(v) for v in np.linspace(start, stop, n))
            span: tuple[float, float] | None = (start, stop)
        else:
            span = None
            values = tuple(float(v) for v in spec.split(","))
    except ValueError as exc:
        if str(exc).startswith("grid:"):
            raise
        raise ValueError(f"grid: {text!r}: expected KEY=START:STOP:N or KEY=a,b,c with numbers") from None
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"grid: {key}: values must be finite")
    return Axis(key, values, span)


def check_count(n: int, field: str = "grid") -> None:
    """A study of `n` points: at least one, at most MAX_POINTS (checked before any is made)."""
    if not 1 <= n <= MAX_POINTS:
        raise ValueError(f"{field}: {n} points; a study has 1 to {MAX_POINTS}")


def grid_points(axes: list[Axis]) -> list[dict[str, float]]:
    """Every combination of the axes' values (the last axis varies fastest); at most MAX_POINTS."""
    keys = [a.key for a in axes]
    if len(set(keys)) != len(keys):
        raise ValueError(f"grid: a key is given twice: {', '.join(keys)}")
    check_count(math.prod(len(a.values) for a in axes))
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(a.values for a in axes))]


def random_points(axes: list[Axis], n: int, seed: int = 0) -> list[dict[str, float]]:
    """n points drawn uniformly within each axis's range (a Latin hypercube: every range evenly covered)."""
    from scipy.stats import qmc

    check_count(n, "random")
    unit = qmc.LatinHypercube(d=len(axes), seed=seed).random(n)
    lows = np.array([a.low for a in axes])
    highs = np.array([a.high for a in axes])
    values = lows + unit * (highs - lows)
    return [{a.key: float(v) for a, v in zip(axes, row, strict=True)} for row in values]


def points_from(grid: list[str], controller: str, random: int | None = None, seed: int = 0) -> list[dict[str, float]]:
    """The points of `--grid` texts: every combination, or `random` samples within their ranges."""
    axes = [parse_axis(g, controller) for g in grid]
    return random_points(axes, random, seed) if random is not None else grid_points(axes)


def split_point(controller: str, point: dict[str, Any]) -> tuple[dict[str, float], dict[str, float], float, int]:
    """(gain overrides, plant overrides, load_kg, seed) of one point."""
    gains: dict[str, float] = {}
    plant: dict[str, float] = {}
    load_kg, seed = 0.0, 0
    for key, value in point.items():
        kind = key_kind(controller, key)
        if kind == "gain":
            gains[key] = value
        elif kind == "plant":
            plant[key] = value
        elif key == "load_kg":
            load_kg = float(value)
        else:
            seed = int(value)
    return gains, plant, load_kg, seed


@dataclass(frozen=True)
class SuggestedAxis:
    """A key a sweep of this controller can span, with a range to start from (START:STOP:N)."""

    key: str
    kind: str  # 'plant' or 'gain'
    start: float
    stop: float
    n: int


# The plant's spans: J from the bare bar to past the 0.8 kg load (NOTES: 0.0085 → 0.036 kg·m²),
# the PCU's lag over the range the paper's rigs showed, A and B ±20 % of the simulator's.
_PLANT_SPANS: dict[str, tuple[float, float, int]] = {"J": (0.005, 0.045, 9), "T_C": (0.05, 0.4, 9)}
_RELATIVE_SPANS: dict[str, tuple[float, float, int]] = {"A": (0.8, 1.2, 5), "B": (0.8, 1.2, 5)}
_GAIN_SPAN = (0.5, 2.0, 7)  # a gain from half to twice its preset's value


def suggested_axes(controller: str) -> list[SuggestedAxis]:
    """The plant's parameters and the controller's gains (every K…, its preset's value halved to
    doubled), each with a range: what an interface offers before the operator edits it."""
    check_controller(controller)
    plant = PlantParams()
    axes = [SuggestedAxis(k, "plant", a, b, n) for k, (a, b, n) in _PLANT_SPANS.items()]
    for k, (lo, hi, n) in _RELATIVE_SPANS.items():
        v = float(getattr(plant, k))
        a, b = sorted((round(v * lo, 6), round(v * hi, 6)))
        axes.append(SuggestedAxis(k, "plant", a, b, n))
    for k, v in PRESETS[controller].validated_gains().model_dump().items():
        if k.startswith("K") and isinstance(v, int | float) and v > 0:
            lo, hi, n = _GAIN_SPAN
            axes.append(SuggestedAxis(k, "gain", round(v * lo, 6), round(v * hi, 6), n))
    return axes
