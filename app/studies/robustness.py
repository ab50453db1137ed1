"""Robustness maps: a metric over two plant parameters, with the analysis's stability boundary.

The metric comes from a sweep (one headless run per cell, on the chosen executor, kept in the
catalog like any sweep); the boundary is where the least damping ratio of the closed loop's
poles crosses zero, computed by the Hurwitz analysis on a finer grid of the same plane, for a
plant whose eq. 3–5 parameters are the cell's. The controller's own model stays nominal.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from app.analysis.summary import stability_of
from app.control.gains import PRESETS, resolve
from app.experiments.runfile import unit_from_name
from app.studies.evaluate import Study
from app.studies.executors import Progress
from app.studies.points import Axis, grid_points, key_kind
from app.studies.sweep import SweepResult, check_metric, run_sweep
from app.units import unit_of
from drivers.params import JointParams
from drivers.sim.params import PlantParams


@dataclass
class RobustnessMap:
    """The grid of a metric and, on a finer grid, the least damping ratio (None without a linear loop)."""

    x: Axis
    y: Axis
    metric: str
    values: npt.NDArray[np.float64]  # [len(y), len(x)]
    damping_x: npt.NDArray[np.float64]
    damping_y: npt.NDArray[np.float64]
    damping: npt.NDArray[np.float64] | None  # [len(damping_y), len(damping_x)]
    sweep: SweepResult

    @property
    def unstable_cells(self) -> int:
        return int(np.sum(self.stable_cells == 0))

    @property
    def stable_cells(self) -> npt.NDArray[np.float64]:
        """1 where the analysis says stable, 0 where unstable, NaN without an analysis (grid of values)."""
        rows = self.sweep.rows
        return np.array([np.nan if r["stable"] is None else float(r["stable"]) for r in rows]).reshape(
            self.values.shape
        )


def _check_axes(controller: str, x: Axis, y: Axis) -> None:
    for a in (x, y):
        if key_kind(controller, a.key) != "plant":
            raise ValueError(f"{a.key}: a robustness map spans plant parameters (J, T_C, A, B, ...)")
    if x.key == y.key:
        raise ValueError(f"y: the same parameter as x ({x.key})")


def damping_grid(study: Study, x: Axis, y: Axis, n: int = 40) -> tuple[Any, Any, Any]:
    """(xs, ys, least damping ratio [ys, xs]) from the analysis; None where there is no linear loop.

    Only eq. 3–5's parameters enter the analysis: an axis of the simulator alone (friction,
    sensors) leaves the damping unchanged along it.
    """
    xs = np.linspace(x.low, x.high, n)
    ys = np.linspace(y.low, y.high, n)
    law = PRESETS[study.controller].law
    gains = resolve(study.controller, study.base_gains)[1].model_dump()
    base = JointParams()
    fields = JointParams.model_fields
    out = np.full((n, n), np.nan)
    for i, yv in enumerate(ys):
        for j, xv in enumerate(xs):
            update = {k: float(v) for k, v in ((x.key, xv), (y.key, yv)) if k in fields}
            s = stability_of(law, gains, base.model_copy(update=update))
            if not s:
                return xs, ys, None
            out[i, j] = s["damping_min"]
    return xs, ys, out


def map_points(study: Study, x: Axis, y: Axis, metric: str) -> list[dict[str, float]]:
    """The map's cells as sweep points (y outer, x inner): axes, metric and count checked (ValueError naming them).

    run_sweep validates every point again before it runs any.
    """
    _check_axes(study.controller, x, y)
    check_metric(study.plan.get("kind"), metric)
    return [{y.key: p[y.key], x.key: p[x.key]} for p in grid_points([y, x])]


def robustness_map(study: Study, x: Axis, y: Axis, metric: str, data_dir: Path, executor: str = "local",
                   workers: int | None = None, progress: Progress | None = None) -> RobustnessMap:  # fmt: skip
    """Sweep the (x, y) grid (y outer, x inner) and compute the boundary."""
    points = map_points(study, x, y, metric)
    analysed = Study(study.controller, study.plan, study.base_gains, analysis=True)
    sweep = run_sweep(analysed, points, data_dir, executor, workers, progress,
                      spec={"robustness": {"x": x.key, "y": y.key, "metric": metric}})  # fmt: skip
    values = np.array([np.nan if r.get(metric) is None else float(r[metric]) for r in sweep.rows])
    xs, ys, damping = damping_grid(analysed, x, y)
    return RobustnessMap(x, y, metric, values.reshape(len(y.values), len(x.values)), xs, ys, damping, sweep)


def plot_map(m: RobustnessMap, path: Path, title: str = "") -> Path:
    """The PNG: the metric as a heat map, the boundary (ζ = 0) in red, unstable cells hatched."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 5.2), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    mesh = ax.pcolormesh(np.array(m.x.values), np.array(m.y.values), m.values, shading="nearest", cmap="viridis")
    unit = unit_from_name(m.metric)
    fig.colorbar(mesh, ax=ax, label=f"{m.metric} ({unit})" if unit else m.metric)
    stable = m.stable_cells
    if np.any(stable == 0):
        ax.contourf(np.array(m.x.values), np.array(m.y.values), (stable == 0).astype(float), levels=[0.5, 1.5],
                    colors="none", hatches=["//"])  # fmt: skip
    if m.damping is not None and np.nanmin(m.damping) < 0 < np.nanmax(m.damping):
        cs = ax.contour(m.damping_x, m.damping_y, m.damping, levels=[0.0], colors="red", linewidths=2.0)
        ax.clabel(cs, fmt={0.0: "ζ = 0 (Hurwitz)"}, fontsize=8)
    if m.damping is not None:
        ax.contour(m.damping_x, m.damping_y, m.damping, levels=[0.1, 0.2, 0.3], colors="white", linewidths=0.6,
                   linestyles="dotted")  # fmt: skip
    nominal = PlantParams()
    nx, ny = getattr(nominal, m.x.key, None), getattr(nominal, m.y.key, None)
    if nx is not None and ny is not None:
        ax.plot([nx], [ny], marker="*", color="white", markersize=12, markeredgecolor="black", label="nominal")
        ax.legend(loc="lower right", fontsize=8)
    ax.set_xlabel(f"{m.x.key} ({unit_of(m.x.key)})")
    ax.set_ylabel(f"{m.y.key} ({unit_of(m.y.key)})")
    ax.set_title(title or f"{m.metric} over {m.x.key} × {m.y.key}", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path
