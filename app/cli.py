"""The `softarm` command line: experiments, analysis, the paper's report, runs, benchmarks.

The contract scripts rely on: `--json` prints exactly one JSON object on stdout; bad input
exits with status 2 and one line on stderr naming the field and what is allowed, having
written nothing.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any, NoReturn

from pydantic import BaseModel, ValidationError

from app.control.gains import GAINS_MODEL, PRESETS, resolve, validation_message
from app.control.layout import Law
from app.errors import UsageError
from app.experiments.plans import PLAN_KINDS, parse_plan
from drivers.params import JointParams
from drivers.sim.params import PlantParams


def _fail(message: str) -> NoReturn:
    print(f"softarm: error: {message}", file=sys.stderr)
    raise SystemExit(2)


class _Parser(argparse.ArgumentParser):
    """argparse that reports errors in one line with status 2 (no usage dump)."""

    def error(self, message: str) -> NoReturn:
        _fail(message)


def parse_assignments(items: list[str] | None, option: str) -> dict[str, Any]:
    """KEY=VALUE pairs; a VALUE that parses as JSON (numbers, lists) is taken as such."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise UsageError(f"{option} {item!r}: expected KEY=VALUE")
        try:
            value: Any = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        if isinstance(value, float) and not math.isfinite(value):
            raise UsageError(f"{key}: must be a finite number (got {raw!r})")
        out[key] = value
    return out


def _validate(model: type[BaseModel], values: dict[str, Any], option: str) -> BaseModel:
    unknown = sorted(set(values) - set(model.model_fields))
    if unknown:
        raise UsageError(f"{option} {unknown[0]}: unknown key; allowed: {', '.join(model.model_fields)}")
    try:
        return model.model_validate(values)
    except ValidationError as exc:
        raise UsageError(validation_message(exc)) from None


def plant_from(items: list[str] | None) -> PlantParams:
    plant = _validate(PlantParams, parse_assignments(items, "--plant"), "--plant")
    assert isinstance(plant, PlantParams)
    try:
        plant.to_array()  # the muscle fit must exist for these A, B
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return plant


def model_from(items: list[str] | None) -> JointParams:
    model = _validate(JointParams, parse_assignments(items, "--model"), "--model")
    assert isinstance(model, JointParams)
    return model


def split_settings(controller: str, settings: dict[str, Any], plan_fields: set[str]) -> tuple[dict, dict]:
    """Route --set keys to the controller's gains or to the plan; anything else is an error."""
    if controller not in PRESETS:
        raise UsageError(f"--controller: unknown {controller!r}; allowed: {', '.join(PRESETS)}")
    gain_fields = set(GAINS_MODEL[PRESETS[controller].law].model_fields)
    gains = {k: v for k, v in settings.items() if k in gain_fields}
    plan = {k: v for k, v in settings.items() if k in plan_fields and k not in gain_fields}
    unknown = sorted(set(settings) - set(gains) - set(plan))
    if unknown:
        allowed = sorted(gain_fields | plan_fields - {"kind"})
        raise UsageError(f"--set {unknown[0]}: unknown key for {controller}; allowed: {', '.join(allowed)}")
    return gains, plan


def _plan_fields(kind: str) -> set[str]:
    from app.experiments import plans
    from app.experiments.plans import PLAN_ADAPTER  # noqa: F401  (models live there)

    for cls in (
        plans.StepPlan,
        plans.SinePlan,
        plans.LoadPlan,
        plans.TorqueStepPlan,
        plans.OpenLoopStepPlan,
        plans.CriticalGainPlan,
    ):
        if cls.model_fields["kind"].default == kind:
            return set(cls.model_fields)
    raise UsageError(f"PLAN: unknown {kind!r}; allowed: {', '.join(PLAN_KINDS)}")


def _print_json(obj: Any) -> None:
    print(json.dumps(obj, indent=None, separators=(",", ":"), allow_nan=False))


# -- commands -------------------------------------------------------------------------------


def cmd_experiment(args: argparse.Namespace) -> int:
    from app.experiments.service import run_experiment

    if args.plan not in PLAN_KINDS:
        raise UsageError(f"PLAN: unknown {args.plan!r}; allowed: {', '.join(PLAN_KINDS)}")
    settings = parse_assignments(args.set, "--set")
    gains, plan_values = split_settings(args.controller, settings, _plan_fields(args.plan))
    if args.duration is not None:
        plan_values["duration_s"] = args.duration
    try:
        plan = parse_plan({"kind": args.plan, **plan_values})
        resolve(args.controller, gains)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    plant = plant_from(args.plant)
    model = model_from(args.model)
    if args.plan == "torque-step" and PRESETS[args.controller].law not in (Law.TORQUE, Law.PI_PI, Law.PI_MBPI):
        raise UsageError(f"--controller: {args.controller} has no torque loop; allowed: torque, pi-pi, pi-mbpi")
    outcome = run_experiment(
        plan,
        args.controller,
        gains,
        plant,
        model,
        seed=args.seed,
        save=not args.no_save,
        data_dir=Path(args.data_dir) if args.data_dir else None,
    )
    summary = outcome.summary()
    if args.json:
        _print_json(summary)
    else:
        from app.report.tables import print_metrics

        print_metrics(summary)
    return 0


def cmd_analyze(args: argparse.Namespace) -> int:
    from app.analysis.summary import analyze

    settings = parse_assignments(args.set, "--set")
    gains, _ = split_settings(args.controller, settings, set())
    try:
        resolve(args.controller, gains)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    plant = plant_from(args.plant)
    critical = None
    extra: dict[str, Any] = {}
    if args.critical_gain:
        from app.experiments.critical import find_critical_gain

        found = find_critical_gain(plant=plant)
        critical = (found.K_crit, found.T_crit_s)
        extra["critical_gain_sim"] = {"K_crit": found.K_crit, "T_crit_s": found.T_crit_s, "trials": found.trials}
    result = {**analyze(args.controller, gains, plant, critical), **extra}
    if args.json:
        _print_json(result)
    else:
        from app.report.tables import print_analysis

        print_analysis(result)
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from app.report.build import build_report

    path = build_report(Path(args.out), seed=args.seed)
    print(f"report written to {path}")
    return 0


def cmd_runs(args: argparse.Namespace) -> int:
    from app.experiments import runs_cli

    return runs_cli.run(args)


def cmd_bench(args: argparse.Namespace) -> int:
    if args.bench_command == "loop":
        from app.rt.bench import bench_loop

        if args.seconds <= 0 or args.readers < 0:
            raise UsageError("--seconds must be > 0 and --readers ≥ 0")
        result = bench_loop(args.seconds, args.readers, args.driver, args.testbed_addr)
        if args.json:
            _print_json(result)
        else:
            from app.report.tables import print_bench_loop

            print_bench_loop(result)
        return 0
    from app.bench import bench_sim

    result = bench_sim(runs=args.runs, json_out=args.json)
    if args.json:
        _print_json(result)
    return 0


def cmd_control(args: argparse.Namespace) -> int:
    from app.rt import control_main

    try:
        return control_main.run(args)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def cmd_record(args: argparse.Namespace) -> int:
    from app.rt.recorder import main as record_main

    return record_main(args.name, Path(args.data_dir) if args.data_dir else None)


def cmd_emulate_testbed(args: argparse.Namespace) -> int:
    from drivers.testbed.emulator import main as emulator_main

    return emulator_main(args.emulator_args)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="softarm", description=__doc__.splitlines()[0])
    p.add_argument("-v", "--verbose", action="store_true", help="log progress and details")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    e = sub.add_parser("experiment", help="run a plan headless on the simulator")
    e.add_argument("plan", metavar="PLAN", help=f"one of: {', '.join(PLAN_KINDS)}")
    e.add_argument("--controller", default="pi-mbpi", help=f"one of: {', '.join(PRESETS)}")
    e.add_argument("--set", action="append", metavar="KEY=VALUE", help="a gain or a plan field")
    e.add_argument("--plant", action="append", metavar="KEY=VALUE", help="a simulator parameter")
    e.add_argument("--model", action="append", metavar="KEY=VALUE", help="the controller's model (eq. 3)")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--duration", type=float, default=None, help="run length, s")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument("--no-save", action="store_true", help="do not write a run file")
    e.add_argument("--data-dir", default=None, help="default: $SOFTARM_DATA_DIR or ./data")
    e.set_defaults(func=cmd_experiment)

    a = sub.add_parser("analyze", help="model numbers, tuning rules and stability of a controller")
    a.add_argument("--controller", default="pi-mbpi", help=f"one of: {', '.join(PRESETS)}")
    a.add_argument("--set", action="append", metavar="KEY=VALUE", help="a gain")
    a.add_argument("--plant", action="append", metavar="KEY=VALUE", help="a model parameter (A, B, J, T_C, ...)")
    a.add_argument(
        "--critical-gain", action="store_true", help="measure K_crit, T_crit on the simulator for the ZN rule"
    )
    a.add_argument("--json", action="store_true")
    a.set_defaults(func=cmd_analyze)

    c = sub.add_parser("control", help="the real-time control process (2 kHz) publishing on shared memory")
    from app.rt.control_main import add_arguments

    add_arguments(c)
    c.set_defaults(func=cmd_control)

    rec = sub.add_parser("record", help="write every live run of a control process to run files")
    rec.add_argument("--name", default="softarm", help="the control process's segment name")
    rec.add_argument("--data-dir", default=None, help="default: $SOFTARM_DATA_DIR or ./data")
    rec.set_defaults(func=cmd_record)

    em = sub.add_parser(
        "emulate-testbed",
        help="the simulated plant behind the testbed's UDP protocol, with fault injection",
        add_help=False,
    )
    em.add_argument("emulator_args", nargs=argparse.REMAINDER, help="see softarm emulate-testbed --help")
    em.set_defaults(func=cmd_emulate_testbed)

    r = sub.add_parser("report", help="reproduce the paper: experiments, figures, numbers")
    r.add_argument("--out", default="data/report")
    r.add_argument("--seed", type=int, default=0)
    r.set_defaults(func=cmd_report)

    runs = sub.add_parser("runs", help="the catalog of recorded runs")
    runs.add_argument("--data-dir", default=None)
    rsub = runs.add_subparsers(dest="runs_command", required=True, parser_class=_Parser)
    rl = rsub.add_parser("list")
    rl.add_argument("--plan", default=None)
    rl.add_argument("--controller", default=None)
    rl.add_argument("--limit", type=int, default=None)
    rl.add_argument("--sweep", default=None, help="only the points of this sweep (left out otherwise)")
    rl.add_argument("--json", action="store_true")
    rs = rsub.add_parser("show")
    rs.add_argument("run_id")
    rs.add_argument("--json", action="store_true")
    rx = rsub.add_parser("export")
    rx.add_argument("run_id")
    rx.add_argument("--format", choices=["csv", "hdf5"], default="csv")
    rx.add_argument("--out", default=None, help="file to write (default: beside the run file)")
    runs.set_defaults(func=cmd_runs)

    b = sub.add_parser("bench", help="benchmarks that print figures")
    bsub = b.add_subparsers(dest="bench_command", required=True, parser_class=_Parser)
    bs = bsub.add_parser("sim", help="simulator speed: one sine run, many runs, python-control peer")
    bs.add_argument("--runs", type=int, default=1000)
    bs.add_argument("--json", action="store_true")
    bl = bsub.add_parser("loop", help="real-time loop timing, optionally with readers hammering the ring")
    bl.add_argument("--seconds", type=float, default=60.0)
    bl.add_argument("--readers", type=int, default=0)
    bl.add_argument("--driver", default="sim", choices=["sim", "testbed"])
    bl.add_argument("--testbed-addr", default=None, metavar="HOST:PORT")
    bl.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench)

    from app.studies.cli import add_commands as add_study_commands

    add_study_commands(sub)
    from app.studies.tune_cli import add_tune_command

    add_tune_command(sub)
    return p


def main(argv: list[str] | None = None, parser: argparse.ArgumentParser | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["emulate-testbed"]:  # its own options, parsed by the emulator
        from drivers.testbed.emulator import main as emulator_main

        return emulator_main(argv[1:])
    args = (parser or build_parser()).parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    try:
        return int(args.func(args))
    except UsageError as exc:
        _fail(str(exc))


if __name__ == "__main__":
    sys.exit(main())
