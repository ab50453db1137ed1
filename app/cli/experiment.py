"""`softarm experiment PLAN` and `softarm analyze`: a plan headless on the simulator, and the model's numbers."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from app.cli import common
from app.cli.common import UsageError
from app.errors import one_line
from app.names import PLAN_KINDS

if TYPE_CHECKING:
    from drivers.params import JointParams
    from drivers.sim.params import PlantParams


def register(commands: common.Commands) -> None:
    from app.cli.calibrations import CALIBRATION
    from app.cli.rigs import RIG

    e = commands.add("experiment", "run a plan headless on the simulator",
                     parents=[RIG, common.CONTROLLER, common.SET, common.PLANT, common.MODEL, CALIBRATION,
                              common.SEED_PARENT, common.JSON, common.DATA_DIR])  # fmt: skip
    e.add_argument("plan", metavar="PLAN", choices=PLAN_KINDS, help=f"one of: {', '.join(PLAN_KINDS)}")
    e.add_argument("--duration", type=common.FINITE, default=None,
                   help=f"run length ({common.DURATION.describe()}; default: the plan's)")  # fmt: skip
    e.add_argument("--no-save", action="store_true", help="do not write a run file")
    e.set_defaults(func=cmd_experiment)

    a = commands.add("analyze", "model numbers, tuning rules and stability of a controller",
                     parents=[RIG, common.CONTROLLER, common.SET, common.PLANT, CALIBRATION, common.JSON,
                              common.DATA_DIR])  # fmt: skip
    a.add_argument("--critical-gain", action="store_true",
                   help="measure K_crit, T_crit on the simulator for the ZN rule")  # fmt: skip
    a.set_defaults(func=cmd_analyze)


def plant_from(items: list[str] | None, file: str | None = None, base: JointParams | None = None) -> PlantParams:
    """--plant-file, then --plant KEY=VALUE over it (over `base`, e.g. a calibration's model), as the
    simulator's parameters (the muscle fit of eq. 1 must exist for these A and B)."""
    from drivers.sim.params import PlantParams

    values = base.model_dump() if base is not None else {}
    values |= common.read_json_object(file, "--plant-file") if file is not None else {}
    values |= common.parse_assignments(items, "--plant")
    option = "--plant" if items or file is None else "--plant-file"
    plant = common.validate_model(PlantParams, values, option)
    try:
        plant.to_array()
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return plant


def model_from(items: list[str] | None, base: JointParams | None = None) -> JointParams:
    """--model KEY=VALUE (over `base`, e.g. a calibration's model) as the controller's model of the joint."""
    from drivers.params import JointParams

    values = (base.model_dump() if base is not None else {}) | common.parse_assignments(items, "--model")
    return common.validate_model(JointParams, values, "--model")


def cmd_experiment(args: argparse.Namespace) -> int:
    """Validate everything (plan, gains, plant, model, seed, data directory), then run and write."""
    from app.control.gains import resolve
    from app.experiments.plans import PLAN_CLASSES, check_plan_controller, parse_plan, runs_controller

    kind = args.plan
    settings = common.parse_assignments(args.set, "--set")
    plan_keys = common.plan_fields(kind)
    # A plan that runs no controller (open-loop-step) takes no gains: --set is the plan's alone.
    closed_loop = runs_controller(PLAN_CLASSES[kind]())
    gains, plan_values = common.split_settings(args.controller if closed_loop else "off", settings, plan_keys)
    if args.duration is not None:
        if "duration_s" in plan_values:  # one of the two would silently win
            raise UsageError(f"duration_s: given twice (--duration {args.duration:g} and --set duration_s="
                             f"{plan_values['duration_s']}); give one")  # fmt: skip
        if not common.DURATION.contains(args.duration):
            raise UsageError(f"duration_s (--duration): {common.DURATION.describe()} (got {args.duration:g})")
        plan_values["duration_s"] = args.duration
    try:
        plan = parse_plan({"kind": kind, **plan_values})
        check_plan_controller(plan, args.controller, field="--controller")
        resolve(args.controller, gains if closed_loop else None)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if not closed_loop and args.controller != "off":
        common.note(f"{kind} drives the valves itself and runs no controller: --controller {args.controller} "
                    "is not used (the run is catalogued under off)")  # fmt: skip
    from app.cli.rigs import check_limits, check_sensors, joint_model, rig_joint, the_rig

    rig = the_rig(args)
    from app.experiments.plans import PathPlan

    if isinstance(plan, PathPlan) and plan.joints:  # a path over joints runs on its first (or --joint, one of them)
        from app.experiments.service import path_target

        try:
            args.joint = path_target(plan, rig if args.rig is not None else None, args.joint)
        except ValueError as exc:
            raise UsageError(str(exc).replace("joint: ", "--joint: ", 1) if str(exc).startswith("joint:")
                             else str(exc)) from None  # fmt: skip
    # The simulator runs the joint's plant; the controller knows its model (or a calibration's) and
    # reads only the sensors the joint has.
    joint = rig_joint(args, takes_limit=True, rig=rig, takes_sensors=True)
    check_sensors(joint, plan, args.controller, gains if closed_loop else None)
    for other in rig.joints:  # the others hold their rest angle under the same controller
        if other.name != joint.name and closed_loop:
            check_sensors(other, None, args.controller, gains)
    plant = plant_from(args.plant, args.plant_file, joint.plant)
    calibration, known = joint_model(args, joint)
    model = model_from(args.model, known)
    check_limits(joint, plan, model, rig)
    root = None if args.no_save else common.data_root(args.data_dir)
    from app.experiments.service import run_experiment  # the engine, once every input is checked

    try:
        outcome = run_experiment(plan, args.controller, gains, plant, model, seed=args.seed, save=not args.no_save,
                                 data_dir=root, calibration=calibration, rig=rig if args.rig is not None else None,
                                 joint=joint.name)  # fmt: skip
    except ValueError as exc:  # what only the run finds out (no oscillation up to kp_high); nothing written
        raise UsageError(str(exc)) from None
    summary = outcome.summary()
    if args.json:
        common.emit_json(summary)
    else:
        from app.report.tables import print_metrics

        print_metrics(summary, common.console())
    return 0


def cmd_analyze(args: argparse.Namespace) -> int:
    """The linear analysis of a controller on the model; gains the analysis cannot take are refused."""
    from app.analysis.summary import ANALYSIS_ERRORS, analyze, run_analysis
    from app.control.gains import resolve

    gains, _ = common.split_settings(args.controller, common.parse_assignments(args.set, "--set"), set())
    try:
        resolve(args.controller, gains)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    from app.cli.rigs import joint_model, rig_joint

    # The analysis judges on a model: the rig's joint's, or a calibration's, with --plant keys over it.
    _, model = joint_model(args, rig_joint(args, takes_limit=True))  # the linear loop about rest: no limit enters
    plant = plant_from(args.plant, args.plant_file, model)
    critical = None
    extra: dict[str, Any] = {}
    if args.critical_gain:
        from app.experiments.critical import find_critical_gain

        try:
            found = find_critical_gain(plant=plant)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        critical = (found.K_crit, found.T_crit_s)
        extra["critical_gain_sim"] = {"K_crit": found.K_crit, "T_crit_s": found.T_crit_s, "trials": found.trials}
    try:
        result = {**run_analysis(analyze, args.controller, gains, plant, critical), **extra}
    except ANALYSIS_ERRORS as exc:
        # Values the models accept, yet beyond the numbers of the analysis (as the server's 422).
        named = ", ".join(gains) or "the gains"
        raise UsageError(f"--set: {named}: no linear analysis for these values ({one_line(exc)})") from None
    if args.json:
        common.emit_json(result)
    else:
        from app.report.tables import print_analysis

        print_analysis(result, common.console())
    return 0
