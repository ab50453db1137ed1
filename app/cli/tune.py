"""`softarm tune`: search a controller's gains on the simulator, print them beside the presets or --json.

The tables go to stdout through rich, the one JSON object through `common.emit_json`; the
progress bar is on stderr, so stdout stays one JSON object with --json.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from app.cli import common
from app.cli.common import UsageError
from app.names import TUNED_PRESETS
from app.studies.choices import (
    DEFAULT_BUDGET,
    DEFAULT_DEMANDS,
    DEMAND_METRICS,
    MIN_BUDGET,
    OBJECTIVES,
    PLAN_CHOICES,
)

if TYPE_CHECKING:
    from rich.table import Table

    from app.studies.tune import Scorecard, TuneResult, TuneSpec

# Columns of the metrics tables: metric, heading with its unit, scale to the shown unit. ITAE
# replaces IAE when it is the objective, so the step table fits 80 columns.
_COLUMNS: tuple[tuple[str, str, float], ...] = (
    ("iae", "IAE (rad·s)", 1.0),
    ("itae", "ITAE (rad·s²)", 1.0),
    ("max_abs_error_rad", "max err (rad)", 1.0),
    ("overshoot_pct", "overshoot (%)", 1.0),
    ("rise_time_s", "rise (s)", 1.0),
    ("settling_time_s", "settle (s)", 1.0),
    ("saturation_fraction", "Δp sat. (%)", 100.0),
)
_STEP_ONLY = {"overshoot_pct", "rise_time_s", "settling_time_s"}
BUDGET = common.Number(MIN_BUDGET, 100_000, integer=True)
SPREAD = common.Number(0.0, 0.5, high_open=True, note="0: nominal only")
MIN_DAMPING = common.Number(0.0, 1.0, high_open=True, note="0: refuse only unstable ones")


def register(commands: common.Commands) -> None:
    """`tune` on the `softarm` commands (its choices from app.studies.choices: the search is imported when it runs)."""
    from app.cli.calibrations import CALIBRATION

    t = commands.add("tune", "search gains on the simulator against the paper's demands (load, ±20 % spread)",
                     parents=[common.PLAN_SET, common.EXECUTOR, CALIBRATION, common.JSON, common.DATA_DIR])  # fmt: skip
    t.add_argument("--controller", default="pi-mbpi", choices=TUNED_PRESETS, metavar="NAME",
                   help=f"one of: {', '.join(TUNED_PRESETS)}")  # fmt: skip
    t.add_argument("--objective", default="iae", choices=OBJECTIVES, metavar="NAME",
                   help=f"worst case minimised: {', '.join(OBJECTIVES)}")  # fmt: skip
    t.add_argument("--demands", default=DEFAULT_DEMANDS,
                   help=f"NAME<LIMIT,… with NAME in {', '.join(DEMAND_METRICS)} ('' for none)")  # fmt: skip
    t.add_argument("--plan", default="step", choices=PLAN_CHOICES, metavar="PLAN",
                   help=f"one of: {', '.join(PLAN_CHOICES)} (the paper's defaults)")  # fmt: skip
    common.add_number(t, "--budget", BUDGET, DEFAULT_BUDGET, "candidates the optimiser may propose")
    common.add_number(t, "--seed", common.SEED, 0, "the optimiser's seed (same seed, same gains)")
    common.add_number(t, "--spread", SPREAD, 0.2, "actuator A, B spread of the scenarios")
    common.add_number(t, "--min-damping", MIN_DAMPING, 0.1,
                      "reject candidates whose least damped linear pole has ζ below this "
                      "(a barely damped loop scores well on IAE and rings on the testbed)")  # fmt: skip
    t.set_defaults(func=cmd_tune)


def spec_from(args: argparse.Namespace) -> TuneSpec:
    """The tune's spec from the options (the parser checked the names); UsageError naming a field."""
    from app.cli.calibrations import profile_model
    from app.studies.tune import TuneSpec, parse_demands

    fields = common.parse_assignments(args.plan_set, "--plan-set")
    model = profile_model(args.calibration, args.data_dir)  # the scenarios' nominal and the controller's model
    try:
        spec = TuneSpec(
            controller=args.controller,
            objective=args.objective,
            demands=parse_demands(args.demands),
            plans=tuple({**plan, **fields} for plan in PLAN_CHOICES[args.plan]),
            budget=args.budget,
            seed=args.seed,
            spread=args.spread,
            min_damping=args.min_damping,
            executor=args.executor,
            workers=args.workers,
            model=model.model_dump() if model is not None else None,
            calibration=args.calibration,
        )
        spec.validate()
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return spec


def cmd_tune(args: argparse.Namespace) -> int:
    """Run the search with a progress bar on stderr; print the tables, or one JSON object with --json."""
    from app.studies.tune import tune

    spec = spec_from(args)
    from app.control.gains import PRESETS

    presets = len(PRESETS[spec.controller].tuned_against)
    with common.progress_bar(args.json) as bar:
        task = bar.add_task(f"tune {spec.controller} ({spec.executor})", total=spec.budget + presets)
        result = tune(spec, progress=lambda n: bar.advance(task, n))
    if args.json:
        common.emit_json(result.to_dict())
        return 0
    out = common.console()
    out.print(gains_table(result))
    for table in metrics_tables(result):
        out.print(table)
    out.print(verdict_table(result))
    out.print(summary_text(result))
    return 0


def _cards(result: TuneResult) -> list[Scorecard]:
    return [result.best, *result.presets]


def _table(title: str) -> Table:
    from rich import box
    from rich.table import Table

    return Table(title=title, box=box.SIMPLE_HEAD, title_justify="left")


def _number_column(table: Table, heading: str, whole_words: bool = False) -> None:
    """Right-aligned, never cut: a 4-digit number always fits; a long heading folds (or wraps at spaces)."""
    width = max(7, *(len(w) for w in heading.split())) if whole_words else 7
    table.add_column(heading, justify="right", min_width=width, overflow="fold")


def gains_table(result: TuneResult) -> Table:
    """The tuned gains and the presets' values of the same gains, with units."""
    from app.report.tables import fmt
    from app.studies.tune import gain_units

    units = gain_units(result.spec.controller)
    table = _table(f"{result.spec.controller} gains: tuned vs presets")
    table.add_column("controller", no_wrap=True)
    for k in result.tuned_gains:
        _number_column(table, f"{k}\n({units[k]})")
    for card in _cards(result):
        table.add_row(card.name, *(fmt(card.gains.get(k)) for k in result.tuned_gains))
    return table


def metrics_tables(result: TuneResult) -> list[Table]:
    """Per plan, the worst case over the scenarios of each metric, with units."""
    from app.report.tables import fmt

    tables = []
    for plan in result.spec.plans:
        kind = str(plan["kind"])
        n = len(result.best.metrics[kind]["scenarios"])
        spread = f", A and B ×{1 - result.spec.spread:g}–{1 + result.spec.spread:g}" if result.spec.spread else ""
        table = _table(f"{kind}: worst case over {n} scenarios (J 0.0085 and 0.036 kg·m²{spread})")
        table.add_column("controller", no_wrap=True)
        columns = [
            (m, h, f)
            for m, h, f in _COLUMNS
            if (kind == "step" or m not in _STEP_ONLY)
            and (m not in ("iae", "itae") or (m == "itae") == (result.spec.objective == "itae"))
        ]
        for _, heading, _ in columns:
            _number_column(table, heading, whole_words=True)
        for card in _cards(result):
            values = [card.worst(kind, m) for m, _, _ in columns]
            cells = [fmt(None if v is None else v * f) for v, (_, _, f) in zip(values, columns, strict=True)]
            table.add_row(card.name, *cells)
        tables.append(table)
    return tables


def verdict_table(result: TuneResult) -> Table:
    """Score, linear stability and each demand's worst case (✓ where met), one column per controller."""
    from app.report.tables import fmt

    cards = _cards(result)
    table = _table(f"tuned vs presets (score: worst-case {result.spec.objective} × demand penalties, lower is better)")
    table.add_column("", no_wrap=True)
    for card in cards:
        _number_column(table, card.name)
    table.add_row("score", *(fmt(c.score) for c in cards))
    table.add_row("stable (linear, every scenario)", *("yes" if c.stable else "NO" for c in cards))
    table.add_row("ζ min (linear)", *(fmt(c.damping_min) for c in cards))
    for i, d in enumerate(result.best.demands):
        checks = [c.demands[i] for c in cards]
        table.add_row(f"{d.demand} (worst)", *(f"{fmt(x.worst)} {'✓' if x.met else '✗'}" for x in checks))
    return table


def summary_text(result: TuneResult) -> str:
    """One line of what the search cost, and where the tuned gains miss a demand."""
    from app.report.tables import fmt

    line = (f"{result.evaluations} candidates simulated, {result.rejected_unstable} rejected by the stability "
            f"analysis without simulation, of {result.candidates} ({result.simulations} runs, "
            f"{result.generations} generations) in {result.wall_s:.1f} s")  # fmt: skip
    missed = [f"{d.demand} (worst {fmt(d.worst)} at {d.scenario})" for d in result.best.demands if not d.met]
    if missed:
        line += "; tuned misses " + ", ".join(missed)
    return line + "; '—' = never (did not rise or settle in some scenario) or not applicable"
