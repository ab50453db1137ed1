"""`softarm report`: the paper's experiments on the simulator, written up as report.md with figures.

Every number in the report is computed when it is built, by the project's own code: the runs
(app.report.runs, through the experiment service, saved to the catalog), the analysis
(app.report.derived), the outcome checks (app.report.checks) and the simulator's parameters.
The paper's own values and the NOTES.md recomputations come from app.paper.PAPER and are
labelled as such. This module only puts the steps in order, reports progress and writes.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path

from app.report.checks import outcome_checks
from app.report.derived import ANALYSIS_STEPS, analyse
from app.report.paper_figures import N_FIGURES, make_figures
from app.report.runs import Runs, RunSpec, run_all, run_specs
from app.report.sections.defaults import section_defaults
from app.report.sections.experiments import section_experiments
from app.report.sections.identification import section_identification
from app.report.sections.inconsistencies import section_inconsistencies
from app.report.sections.notes import section_notes
from app.report.sections.outcome import section_outcome
from app.report.sections.plant import section_plant
from app.report.sections.runs import intro, section_runs
from app.report.sections.torque import section_torque

__all__ = ["Progress", "RunSpec", "Runs", "build_report", "report_steps", "run_specs"]

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]
"""Called after each step of a build with (what was just done, steps done, steps in all)."""


def report_steps() -> int:
    """How many steps a build reports: each run, each part of the analysis, each figure, the write."""
    return len(run_specs()) + ANALYSIS_STEPS + N_FIGURES + 1


class _Steps:
    """Counts the build's steps, logs each at INFO and passes it to the caller's progress callback."""

    def __init__(self, total: int, progress: Progress | None) -> None:
        self.total = total
        self.done = 0
        self._progress = progress

    def __call__(self, what: str) -> None:
        self.done += 1
        log.info("report %d/%d: %s", self.done, self.total, what)
        if self._progress is not None:
            self._progress(what, self.done, self.total)


def build_report(out_dir: Path, seed: int = 0, progress: Progress | None = None) -> Path:
    """Run the paper's experiments, draw the figures, write `out_dir/report.md`; returns its path.

    Args:
        out_dir: Directory for report.md and its PNG figures (created if missing).
        seed: Seed of every run (the simulator's sensor noise), so a build is reproducible.
        progress: Called after each of the `report_steps()` steps with (what, done, total),
            e.g. to drive a progress bar; every step is also logged at INFO.
    """
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    step = _Steps(report_steps(), progress)
    runs = run_all(run_specs(), seed, step)
    t_runs = time.perf_counter()
    analysis = analyse(seed, step)
    figs = make_figures(out_dir, analysis, runs, step)
    t_figs = time.perf_counter()
    body = [
        section_runs(runs),
        section_notes(analysis, runs),
        section_identification(analysis, runs, figs),
        section_experiments(runs, figs),
        section_torque(analysis, runs, figs),
        section_outcome(outcome_checks(analysis, runs)),
        section_defaults(analysis, runs, figs),
        section_inconsistencies(analysis),
        section_plant(analysis, runs),
    ]
    t_end = time.perf_counter()
    text = "\n\n".join([intro(seed, t_runs - t0, t_figs - t_runs, t_end - t0), *body]) + "\n"
    path = out_dir / "report.md"
    path.write_text(text, encoding="utf-8")
    step(f"wrote {path}")
    return path
