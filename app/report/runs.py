"""The report's runs: the paper's experiments with its controllers, run through the service.

Each run goes through app.experiments.service.run_experiment (the one engine), is saved as a run
file and catalogued, and is looked up afterwards by (experiment, controller).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from app.experiments.plans import LoadPlan, Plan, SinePlan, parse_plan
from app.experiments.service import Outcome, run_experiment
from app.report._markdown import num

log = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]

# The controllers the paper compares, the paper's raw cascade gains, and who has a torque loop.
MAIN_CONTROLLERS: tuple[str, ...] = ("pid-zn", "pid-chr", "pi-pi", "pi-mbpi")
PIDS: tuple[str, ...] = ("pid-zn", "pid-chr")
PAPER_GAIN_CONTROLLERS: tuple[str, ...] = ("pi-pi-paper", "pi-mbpi-paper")
POSITION_CONTROLLERS: tuple[str, ...] = (*MAIN_CONTROLLERS, *PAPER_GAIN_CONTROLLERS)
TORQUE_CONTROLLERS: tuple[str, ...] = ("pi-pi", "pi-mbpi", "pi-pi-paper", "pi-mbpi-paper")
CASCADES: tuple[str, ...] = ("pi-mbpi-paper", "pi-pi-paper", "pi-mbpi", "pi-pi")
POSITION_EXPERIMENTS: tuple[str, ...] = ("step", "sine", "load")

SINE_TEXT = f"{num(SinePlan().amplitude_rad)} sin {num(SinePlan().omega_rad_s)}t"
"""The sine reference of (b) as the report writes it ("0.15 sin 2t"), from SinePlan's defaults."""

LOAD_TEXT = f"{num(LoadPlan().mass_kg)} kg load"
"""The load of (c) as the report writes it ("0.8 kg load"), from LoadPlan's default."""

EXPERIMENT_TITLES: dict[str, str] = {
    "step": "(a) steps",
    "sine": f"(b) sine {SINE_TEXT}",
    "load": f"(c) steps with {LOAD_TEXT}",
    "torque-step": "torque step (joint clamped)",
    "open-loop-step": "open-loop Δp step",
    "critical-gain": "critical gain (P only)",
}
"""How the report names each experiment (plan kind)."""


@dataclass(frozen=True)
class RunSpec:
    """One run of the report: an experiment (plan kind) and a controller."""

    experiment: str
    controller: str

    def plan(self) -> Plan:
        """The experiment's plan with its defaults (the paper's)."""
        return parse_plan({"kind": self.experiment})


def run_specs() -> list[RunSpec]:
    """Every run the report needs, in the order they are run and listed."""
    specs = [RunSpec(e, c) for e in POSITION_EXPERIMENTS for c in POSITION_CONTROLLERS]
    specs += [RunSpec("torque-step", c) for c in TORQUE_CONTROLLERS]
    specs += [RunSpec("open-loop-step", "off"), RunSpec("critical-gain", "p-only")]
    return specs


@dataclass
class Runs:
    """The report's finished runs by (experiment, controller), in the order they ran."""

    outcomes: dict[tuple[str, str], Outcome] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.outcomes)

    def __iter__(self) -> Iterator[tuple[RunSpec, Outcome]]:
        return ((RunSpec(e, c), o) for (e, c), o in self.outcomes.items())

    def ch(self, experiment: str, controller: str) -> dict[str, Array]:
        """The 2 kHz channels of one run."""
        return self.outcomes[(experiment, controller)].result.channels()

    def met(self, experiment: str, controller: str) -> dict[str, Any]:
        """The metrics of one run."""
        return self.outcomes[(experiment, controller)].metrics


def run_all(specs: Sequence[RunSpec], seed: int, done: Callable[[str], None] | None = None) -> Runs:
    """Run, save and catalogue every spec (catalog in the SOFTARM_DATA_DIR default).

    `done` is called after each run with what ran ("run step · pid-zn").
    """
    runs = Runs()
    for spec in specs:
        outcome = run_experiment(spec.plan(), spec.controller, seed=seed, save=True, data_dir=None)
        runs.outcomes[(spec.experiment, spec.controller)] = outcome
        what = f"run {spec.experiment} · {spec.controller}"
        log.info("%s: %s in %.2f s", what, outcome.run_id, outcome.wall_s)
        if done is not None:
            done(what)
    return runs
