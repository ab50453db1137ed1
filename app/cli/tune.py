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
    from app.studies.tune import TuneSpec

BUDGET = common.Number(MIN_BUDGET, 100_000, integer=True)
SPREAD = common.Number(0.0, 0.5, high_open=True, note="0: nominal only")
MIN_DAMPING = common.Number(0.0, 1.0, high_open=True, note="0: refuse only unstable ones")


def register(commands: common.Commands) -> None:
    """`tune` on the `softarm` commands (its choices from app.studies.choices: the search is imported when it runs)."""
    from app.cli.calibrations import CALIBRATION
    from app.cli.rigs import RIG

    t = commands.add("tune", "search gains on the simulator against the paper's demands (load, ±20 % spread)",
                     parents=[common.PLAN_SET, common.EXECUTOR, CALIBRATION, RIG, common.JSON,
                              common.DATA_DIR])  # fmt: skip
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
    from app.cli.rigs import study_joint
    from app.studies.tune import TuneSpec, parse_demands

    fields = common.parse_assignments(args.plan_set, "--plan-set")
    plans = [{**plan, **fields} for plan in PLAN_CHOICES[args.plan]]
    on = study_joint(args, args.controller, plans, None)  # its plant the scenarios' nominal, its model known
    if on is None:
        model = profile_model(args.calibration, args.data_dir)  # the scenarios' nominal and the controller's model
        plant, calibration, stream, limit = None, args.calibration, 0, None
    else:
        plant, model, calibration, stream, limit = on
    try:
        spec = TuneSpec(
            controller=args.controller,
            objective=args.objective,
            demands=parse_demands(args.demands),
            plans=tuple(plans),
            budget=args.budget,
            seed=args.seed,
            spread=args.spread,
            min_damping=args.min_damping,
            executor=args.executor,
            workers=args.workers,
            model=model.model_dump() if model is not None else None,
            calibration=calibration,
            plant=plant,
            noise_stream=stream,
            limit_rad=limit,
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
    from app.report.tune_tables import print_tune

    print_tune(result, common.console())
    return 0
