"""The static characteristic from a static-ladder run: the settled angle at each held Δp.

Up and down the ladder the same Δp settles at different angles (the tube's hysteresis); the
static gain K_J (eq. 8, rad per kg/cm²) is the slope of the angle against Δp through all levels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from app.ident.signals import RunSignals

Vec = npt.NDArray[np.float64]

SETTLED_SHARE = 0.3
"""The last share of each hold averaged as the settled angle."""


@dataclass(frozen=True)
class StaticMap:
    """Levels in the order held, the settled angle at each, K_J and the hysteresis loop's width."""

    dp_kgcm2: tuple[float, ...]
    angle_rad: tuple[float, ...]
    rising: tuple[bool, ...]
    K_J_rad_per_kgcm2: float
    hysteresis_rad: float | None

    def as_dict(self) -> dict[str, object]:
        return {"dp_kgcm2": list(self.dp_kgcm2), "angle_rad": list(self.angle_rad), "rising": list(self.rising),
                "K_J_rad_per_kgcm2": self.K_J_rad_per_kgcm2, "hysteresis_rad": self.hysteresis_rad}  # fmt: skip


def static_map(run: RunSignals, lead_s: float, hold_s: float, levels: list[float]) -> StaticMap:
    """The settled angle at each level of the ladder (its schedule: lead_s, hold_s, levels)."""
    t = run.t_s - run.t_s[0]
    settled: list[float] = []
    for i in range(len(levels)):
        start = lead_s + (i + 1 - SETTLED_SHARE) * hold_s
        stop = lead_s + (i + 1) * hold_s
        window = run.angle_rad[(t >= start) & (t < stop)]
        settled.append(float(np.mean(window)) if window.size else float("nan"))
    dp = np.array(levels)
    angle = np.array(settled)
    ok = np.isfinite(angle)
    if ok.sum() < 2:
        raise ValueError(f"run {run.run_id}: too short for its ladder ({int(ok.sum())} levels held)")
    slope = float(np.polyfit(dp[ok], angle[ok], 1)[0])
    previous = np.concatenate([[0.0], dp[:-1]])
    rising = dp > previous
    widths = []
    for level in np.unique(np.round(dp[ok], 9)):
        same = np.isclose(dp, level) & ok
        up, down = angle[same & rising], angle[same & ~rising]
        if up.size and down.size:
            widths.append(float(np.max(np.abs(up[:, None] - down[None, :]))))
    return StaticMap(tuple(float(v) for v in dp), tuple(settled), tuple(bool(v) for v in rising), slope,
                     max(widths) if widths else None)  # fmt: skip
