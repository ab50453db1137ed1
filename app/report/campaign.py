"""`softarm report --campaign ID`: a campaign's results as markdown beside its figures.

From the data directory alone (the queue's store and the catalog), so a campaign run overnight
can be reported without a server: a table of every item with each headline metric over its
completed repeats (mean ± spread, from app.campaigns.summary, the API's and the panel's too), its
runs and how each ended, and one overlay per plan of every completed run's angle against its
reference.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from app.campaigns.store import QUEUE_FILENAME, QueueStore
from app.campaigns.summary import campaign_summary
from app.experiments.catalog import Catalog
from app.experiments.runfile import atomic_write_text, read_run, unit_from_name
from app.report._markdown import num, table
from app.report.figures import Panel, Trace, controller_color, time_series_figure

METRICS = ("rise_time_s", "overshoot_pct", "settling_time_s", "iae", "max_abs_error_rad", "phase_lag_deg")
Progress = Callable[[str, int, int], None]


def _cell(m: dict[str, Any] | None) -> str:
    if not m or m.get("mean") is None:
        return "—"
    spread = f" ± {num(m['std'])}" if m.get("std") is not None else ""
    return f"{num(m['mean'])}{spread} (n {m['n']})"


def _overlay(out: Path, plan: str, runs: list[tuple[str, str, Path]]) -> Path:
    """Every completed run of one plan kind: its angle (°) over run time, its reference dashed."""
    traces = []
    for i, (run_id, controller, path) in enumerate(runs):
        _, data = read_run(path)
        t = data["t_s"] - data["t_s"][0]
        if i == 0:
            traces.append(Trace("reference", t, np.degrees(data["reference_rad"]), color="black", linestyle="--"))
        traces.append(Trace(f"{controller} {run_id[-8:]}", t, np.degrees(data["angle_rad"]),
                            color=controller_color(controller), linewidth=0.9))  # fmt: skip
    return time_series_figure(out / f"overlay-{plan}.png", f"{plan}: every completed run",
                              [Panel("angle (°)", traces)], xlabel="run time (s)")  # fmt: skip


def campaign_report(data_root: Path, campaign_id: str, out: Path, progress: Progress | None = None) -> Path:
    """Write `out/report.md` and its figures for campaign `campaign_id`; ValueError if there is none."""
    if not (data_root / QUEUE_FILENAME).is_file():  # nothing to report, and nothing created
        raise ValueError(f"--campaign: {data_root} holds no queue (no campaign was ever added there)")
    store, catalog = QueueStore(data_root), Catalog(data_root)
    summary = campaign_summary(store, catalog, campaign_id)
    if summary is None:
        known = ", ".join(c["campaign_id"] for c in store.campaigns()[:5]) or "none yet"
        raise ValueError(f"--campaign: no campaign {campaign_id!r} in {data_root} (newest: {known})")
    out.mkdir(parents=True, exist_ok=True)
    counts = ", ".join(f"{n} {s}" for s, n in sorted(summary["entries"].items()))
    lines = [f"# Campaign {summary['name']} ({campaign_id})", "",
             f"Added {summary['added_utc']} by {summary['added_by']}; entries: {counts}.", "",
             "## Items", "", "Each headline metric over the item's completed runs: mean ± spread (sample "
             "standard deviation) and how many; a run that tripped or was aborted is listed below, not averaged.",
             ""]  # fmt: skip
    shown = [m for m in METRICS if any(m in it["metrics"] for it in summary["items"])]
    header = ["item", "plan", "controller", "completed", *[f"{m} ({unit_from_name(m)})" if unit_from_name(m) else m
                                                            for m in shown]]  # fmt: skip
    rows = [[str(it["item"]), it["plan"], it["controller"],
             f"{sum(r['status'] == 'completed' for r in it['runs'])}/{it['repeats']}",
             *[_cell(it["metrics"].get(m)) for m in shown]] for it in summary["items"]]  # fmt: skip
    lines += [table(header, rows), "", "## Runs", ""]
    runs = [r for it in summary["items"] for r in it["runs"]]
    lines += [table(["entry", "item", "repeat", "status", "run", "why"],
                    [[str(r["entry_id"]), str(r["item"]), f"{r['repeat'] + 1}/{r['repeats']}", r["status"],
                      r["run_id"] or "—", r["detail"] or ""] for r in runs]), ""]  # fmt: skip
    by_plan: dict[str, list[tuple[str, str, Path]]] = {}
    for r in runs:
        entry = catalog.get(r["run_id"]) if r["status"] == "completed" and r["run_id"] else None
        if entry is not None and entry.path.is_file():
            by_plan.setdefault(r["plan"], []).append((r["run_id"], r["controller"], entry.path))
    lines += ["## Overlays", ""]
    for i, (plan, plan_runs) in enumerate(sorted(by_plan.items())):
        if progress is not None:
            progress(f"overlay of {plan}", i, len(by_plan))
        fig = _overlay(out, plan, plan_runs)
        lines += [f"![{plan}: every completed run]({fig.name})", ""]
    if not by_plan:
        lines += ["No completed run to draw yet.", ""]
    path = atomic_write_text(out / "report.md", "\n".join(lines))
    if progress is not None:
        progress("written", len(by_plan), max(1, len(by_plan)))
    return path
