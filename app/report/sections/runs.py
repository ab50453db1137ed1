"""The report's opening: its title and how it was built, and the list of its catalogued runs."""

from __future__ import annotations

from app.experiments.catalog import data_dir as default_data_dir
from app.report._markdown import num, table
from app.report.runs import EXPERIMENT_TITLES, Runs


def intro(seed: int, wall_runs_s: float, wall_figs_s: float, wall_total_s: float) -> str:
    return "\n\n".join(
        [
            "# softarm: reproduction of 'Improved control of a humanoid arm driven by pneumatic actuators'",
            "The paper's experiments (a) steps, (b) sine, (c) steps with load, the inner torque loop's step, "
            "the open-loop identification step and the Ziegler–Nichols experiment, run on the project's "
            f"simulator (seed {seed}) with PID-ZN, PID-CHR, PI-PI and PI-MBPI, and the paper's raw cascade "
            "gains beside the retuned defaults.",
            "Conventions: angles and angle errors in degrees; gains and model constants per rad and per "
            "kg/cm², as in the paper. Every number below was computed when this report was built; paper "
            "values are labelled as the paper's.",
            f"Built in {num(wall_total_s, 2)} s (runs {num(wall_runs_s, 2)} s, analysis and figures "
            f"{num(wall_figs_s, 2)} s).",
        ]
    )


def section_runs(runs: Runs) -> str:
    """Every run's id, experiment and controller, and where the catalog is."""
    rows = [
        [
            f"`{o.run_id}`",
            EXPERIMENT_TITLES[s.experiment],
            s.controller,
            f"{num(o.result.sim_s)} s",
            f"{num(o.wall_s * 1e3)} ms",
        ]
        for s, o in runs
    ]
    return (
        "## Runs\n\n"
        f"All {len(runs)} runs are saved as run files and catalogued in `{default_data_dir()}` "
        "(`softarm runs` lists them).\n\n" + table(["run id", "experiment", "controller", "simulated", "wall"], rows)
    )
