"""What a study may be asked for: the plans a sweep runs, the point cap, where it runs, what tune searches.

Light to import on purpose (the plan table, not the search, the engine or scipy): the CLI builds
its options from these tables when it starts, so `softarm --help` does not pay for a study. The
rules (`parse_executor`, `MAX_POINTS`) are the one copy every interface checks: `softarm
sweep`, `robustness`, `tune` and POST /api/sweeps.
"""

from __future__ import annotations

import re
from typing import Any

from app.names import PLAN_KINDS
from app.paper import PAPER

STUDY_PLANS: tuple[str, ...] = tuple(k for k in PLAN_KINDS if k != "critical-gain")
"""The plans a study point runs: every plan kind but critical-gain (a search over runs, not one run)."""

MAX_POINTS = 100_000
"""The most points one sweep (or robustness map) may have: a grid is refused before it is built."""

EXECUTOR_RULE = "local, or dask://HOST:PORT (a running Dask scheduler, PORT 1–65535)"
_DASK = re.compile(r"dask://([A-Za-z0-9._-]+):([0-9]{1,5})")
MAX_PORT = 65535


def parse_executor(text: str, field: str = "executor") -> str | None:
    """None for `local`, else the scheduler's address (`tcp://HOST:PORT`); ValueError naming `field`."""
    if text == "local":
        return None
    m = _DASK.fullmatch(text)
    if m is None or not 1 <= int(m.group(2)) <= MAX_PORT:
        raise ValueError(f"{field}: {EXECUTOR_RULE} (got {text[:60]!r})")
    return f"tcp://{m.group(1)}:{int(m.group(2))}"


# -- tune -------------------------------------------------------------------------------------

OBJECTIVES: dict[str, str] = {"iae": "iae", "itae": "itae", "max-error": "max_abs_error_rad"}
"""--objective names → the metric whose worst case over the scenarios is minimised."""

DEMAND_METRICS: dict[str, str] = {
    "overshoot": "overshoot_pct",
    "settle": "settling_time_s",
    "rise": "rise_time_s",
    "error": "max_abs_error_rad",
    "saturation": "saturation_fraction",
}
"""--demands names → metrics. The first three are step metrics: they apply to step plans only.

`saturation` (the fraction of the run with Δp at the valve's limit) is what catches chattering:
high gains that the linear analysis calls stable can limit-cycle on the noisy, quantised,
200 Hz-outer-loop simulator, which a low IAE alone would reward.
"""

STEP_METRICS = frozenset({"overshoot_pct", "settling_time_s", "rise_time_s"})

PLAN_CHOICES: dict[str, tuple[dict[str, Any], ...]] = {
    "step": ({"kind": "step"},),
    "sine": ({"kind": "sine"},),
    "both": ({"kind": "step"}, {"kind": "sine"}),
}
"""--plan names → the plans (the paper's experiments (a) and (b) with their defaults)."""

DEFAULT_DEMANDS = f"overshoot<{PAPER.overshoot_max_pct.printed},saturation<0.1"
"""The paper's demand (3), and no chattering (see DEMAND_METRICS)."""
DEFAULT_BUDGET = 400
MIN_BUDGET = 5
"""Candidates the optimiser may propose (the presets come on top): the default, and the fewest."""
