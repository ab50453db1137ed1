"""Timing statistics for the loop: log-binned histograms updated in O(1) per tick.

Percentiles come from the cumulative histogram (2 % bins from 10 ns to seconds), so
publishing p50/p99/p99.9 costs a pass over 1000 bins, never a sort in the loop.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from drivers.jit import jit

N_BINS = 1000
RATIO = 1.02
FLOOR_NS = 10.0
_LOG_RATIO = math.log(RATIO)

# Histogram vector layout: [count, max, bins...]
T_COUNT = 0
T_MAX = 1
T_BINS = 2
HIST_LEN = T_BINS + N_BINS


def new_histogram() -> npt.NDArray[np.float64]:
    return np.zeros(HIST_LEN)


@jit
def record(h: npt.NDArray[np.float64], value_ns: float) -> None:
    """Count one value (ns); negative values count as zero."""
    v = max(value_ns, 0.0)
    k = 0
    if v > FLOOR_NS:
        k = min(int(math.log(v / FLOOR_NS) / _LOG_RATIO) + 1, N_BINS - 1)
    h[T_BINS + k] += 1.0
    h[T_COUNT] += 1.0
    if v > h[T_MAX]:
        h[T_MAX] = v


@jit
def percentile(h: npt.NDArray[np.float64], q: float) -> float:
    """The q-quantile (0..1) in ns: the upper edge of the bin holding it (2 % resolution)."""
    n = h[T_COUNT]
    if n == 0.0:
        return 0.0
    target = q * n
    acc = 0.0
    for k in range(N_BINS):
        acc += h[T_BINS + k]
        if acc >= target:
            edge = FLOOR_NS * math.exp(k * _LOG_RATIO) if k > 0 else FLOOR_NS
            return min(edge, h[T_MAX])
    return h[T_MAX]


def count_above(h: npt.NDArray[np.float64], value_ns: float) -> float:
    """How many values were above value_ns (to the bins' 2 % resolution: the bins above its bin)."""
    k = 0 if value_ns <= FLOOR_NS else min(int(math.log(value_ns / FLOOR_NS) / _LOG_RATIO) + 1, N_BINS - 1)
    return float(h[T_BINS + k + 1 :].sum())


def summary_us(h: npt.NDArray[np.float64]) -> dict[str, float]:
    """p50, p99, p99.9 and max in µs."""
    return {
        "p50": percentile(h, 0.5) / 1e3,
        "p99": percentile(h, 0.99) / 1e3,
        "p999": percentile(h, 0.999) / 1e3,
        "max": float(h[T_MAX]) / 1e3,
    }


@jit
def record_tick(
    late: npt.NDArray[np.float64],
    period: npt.NDArray[np.float64],
    compute: npt.NDArray[np.float64],
    publish: npt.NDArray[np.float64],
    late_ns: float,
    period_ns: float,
    compute_ns: float,
    publish_ns: float,
) -> None:
    """One tick's four timings in one call (the loop pays one dispatch, not four)."""
    record(late, late_ns)
    record(period, period_ns)
    record(compute, compute_ns)
    record(publish, publish_ns)
