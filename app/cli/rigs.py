"""`softarm rigs [list] | rigs show NAME|FILE`: the rig descriptions, shipped and the lab's own."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any, NamedTuple

from app.cli import common
from app.cli.common import UsageError

if TYPE_CHECKING:
    from app.experiments.plans import Plan
    from app.rigs.model import Rig, RigJoint
    from drivers.params import JointParams

RIG = argparse.ArgumentParser(add_help=False)
RIG.add_argument("--rig", default=None, metavar="NAME|FILE",
                 help="the rig (softarm rigs; default: testbed, the paper's joint)")  # fmt: skip
RIG.add_argument("--joint", default=None, metavar="NAME", help="the rig's joint this runs on (default: its first)")


def register(commands: common.Commands) -> None:
    r = commands.add_group("rigs", "the rig descriptions (shipped, and the lab's in DATA_DIR/rigs): list, show",
                           parents=[common.JSON, common.DATA_DIR], required=False)  # fmt: skip
    r.set_defaults(func=cmd_list)
    leaf = argparse.ArgumentParser(add_help=False)
    leaf.add_argument("--data-dir", default=argparse.SUPPRESS, metavar="DIR", help=common.DATA_DIR_HELP)
    leaf.add_argument("--json", action="store_true", default=argparse.SUPPRESS, help="print one JSON object on stdout")
    rl = commands.add("rigs list", "every rig: its name, where it is from, its joints", parents=[leaf])
    rl.set_defaults(func=cmd_list)
    rs = commands.add("rigs show", "one rig as the file a lab copies and edits (YAML; --json: JSON)", parents=[leaf])
    rs.add_argument("rig", metavar="NAME|FILE", help="a rig's name, or a rig file")
    rs.set_defaults(func=cmd_show)


def the_rig(args: argparse.Namespace) -> Rig:
    """--rig as the rig a command runs on (the testbed by default); UsageError naming the option."""
    from app.rigs.store import is_shipped, load_rig

    shipped = args.rig is None or is_shipped(args.rig)
    root = None if shipped else common.data_root(getattr(args, "data_dir", None))  # a lab's rig is in its data
    try:
        return load_rig(args.rig, root)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def rig_joint(
    args: argparse.Namespace, takes_limit: bool = False, rig: Rig | None = None, takes_sensors: bool = False
) -> RigJoint:
    """--rig and --joint as the joint a command runs on; UsageError naming the option. What of the
    joint the command does not take yet (`takes_limit`: its angle limit; `takes_sensors`: which
    sensors it has, checked by check_sensors) is said in a note."""
    rig = rig or the_rig(args)
    try:
        joint = rig.joint(args.joint, "--joint")
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    note_untaken(rig, joint, takes_limit, takes_sensors)
    return joint


def live_joints(args: argparse.Namespace) -> tuple[Rig | None, list[tuple[RigJoint, str | None, JointParams]]]:
    """The control process's rig from --rig (None: none named, the testbed's one joint) and every
    joint of it with the calibration and model the controller starts on (--calibration: the first
    joint's); UsageError naming the option. The loop runs every joint, so --joint is refused."""
    if args.joint is not None:
        raise UsageError(f"--joint: the control process runs every joint of the rig (got {args.joint!r}); "
                         "a command or request names the joint it addresses")  # fmt: skip
    rig = the_rig(args)
    joints = []
    for i, joint in enumerate(rig.joints):
        note_untaken(rig, joint, takes_limit=True, takes_sensors=True, rig_wide=i == 0)
        check_sensors(joint, None, getattr(args, "controller", "off"), None)  # the controller it starts with
        given = getattr(args, "calibration", None) if i == 0 else None
        calibration = given if given is not None else joint.calibration
        from app.cli.calibrations import profile_model

        option = "--calibration" if given is not None else f"joints.{joint.name}.calibration"
        model = profile_model(calibration, getattr(args, "data_dir", None), joint.controller_model(), option)
        assert model is not None  # a base was given
        joints.append((joint, calibration, model))
    return (rig if args.rig is not None else None), joints


def note_untaken(rig: Rig, joint: RigJoint, takes_limit: bool, takes_sensors: bool, rig_wide: bool = True) -> None:
    """A note naming what of the joint (and, `rig_wide`, of the rig) a command does not take yet:
    said, not ignored in silence."""
    from app.rigs.model import Sensors, TestbedLink

    untaken = [k for k, v in (("angle_limit_rad", joint.angle_limit_rad is not None and not takes_limit),
                              ("sensors", joint.sensors != Sensors() and not takes_sensors),
                              ("channel", joint.channel is not None),
                              ("testbed", rig.testbed != TestbedLink() and rig_wide)) if v]  # fmt: skip
    if untaken:
        common.note(f"rig {rig.name}, joint {joint.name}: {', '.join(untaken)} not yet taken here (the simulator "
                    "measures everything, the limit is its muscles', the board's address --testbed-addr)")  # fmt: skip


def check_sensors(
    joint: RigJoint, plan: dict[str, Any] | Plan | None, controller: str, gains: dict[str, Any] | None
) -> None:
    """UsageError, one line, when the controller (as `plan` runs it; None: holding a set-point) reads
    a sensor the joint does not have: the law's needs (app.control.laws.sensors_read) against the
    joint's `sensors`."""
    from app.control.gains import resolve
    from app.control.laws import sensors_read
    from app.experiments.plans import parse_plan, runs_controller
    from app.experiments.program import plan_gains

    try:
        run = parse_plan(plan) if isinstance(plan, dict) else plan
        if run is not None and not runs_controller(run):
            return
        spec, g_model = resolve(controller, gains if gains else None)
        g = g_model.to_vector()
        law = spec.law if run is None else plan_gains(run.program(), spec.law, g)
    except ValueError as exc:  # a bad plan field or gain: the line the command gives without a rig
        raise UsageError(str(exc)) from None
    missing = [name for name in sensors_read(law, g) if not getattr(joint.sensors, name)]
    if missing:
        how = run.kind if run is not None else "holding"
        raise UsageError(f"--controller: {controller} ({how}) reads the joint's {' and '.join(missing)} "
                         f"sensors; joint {joint.name} has none (sensors.{missing[0]}: false)")  # fmt: skip


def check_limits(joint: RigJoint, plan: Plan, model: JointParams, rig: Rig | None = None) -> None:
    """UsageError, one line naming the plan's field, when its reference leaves the joint's limits
    less the loop's margin (its `angle_limit_rad`, or its muscles'): the check the live loop makes.
    A path over several joints: each joint's column against that joint's limits (on `rig`)."""
    from app.control.gains import model_vector
    from app.control.layout import M
    from app.experiments.plans import PathPlan
    from app.experiments.program import path_extent_rad

    def phimax(j: RigJoint, m: JointParams) -> float:
        return float(model_vector(m, limit_rad=j.angle_limit_rad)[M.PHIMAX])

    def why(j: RigJoint) -> str:
        return f"joint {j.name}'s " + ("angle_limit_rad" if j.angle_limit_rad is not None else "muscles' limit")

    if isinstance(plan, PathPlan) and plan.joints and rig is not None:
        prog = plan.program()
        for c, name in enumerate(plan.joints):
            other = rig.joint(name)
            limit = phimax(other, model if name == joint.name else other.controller_model())
            extent = path_extent_rad(prog, c)
            if extent > limit:
                raise UsageError(f"waypoints: joint {name}'s angle reaches ±{extent:.4g} rad; it must stay within "
                                 f"±{limit:.4g} rad ({why(other)} less the loop's margin)")  # fmt: skip
        return
    problem = plan.limits_error(phimax(joint, model), f"{why(joint)} less the loop's margin")
    if problem is not None:
        raise UsageError(f"{problem[0]}: {problem[1]}")


def joint_model(args: argparse.Namespace, joint: RigJoint) -> tuple[str | None, JointParams]:
    """The controller's model of the joint and the calibration it is from: --calibration's profile,
    else the joint's own calibration, else the joint's model (None: no profile)."""
    from app.cli.calibrations import profile_model

    given = getattr(args, "calibration", None)
    calibration = given if given is not None else joint.calibration
    model = profile_model(calibration, getattr(args, "data_dir", None), joint.controller_model())
    assert model is not None  # a base was given
    return calibration, model


class StudyJoint(NamedTuple):
    """A study's joint: its plant, the controller's model of it, the calibration that is from, its
    noise stream and its angle limit (None: its muscles')."""

    plant: dict[str, Any]
    model: JointParams
    calibration: str | None
    stream: int
    limit_rad: float | None


def study_joint(
    args: argparse.Namespace, controller: str, plans: list[dict[str, Any]], gains: dict[str, Any] | None
) -> StudyJoint | None:
    """A study's joint from --rig and --joint; None when neither is given (the paper's joint).
    UsageError when the controller on a plan of the study reads a sensor the joint lacks, or a plan
    leaves the joint's limits (each point runs within them, tripping there as the live loop)."""
    if args.rig is None and args.joint is None:
        return None
    rig = the_rig(args)
    joint = rig_joint(args, takes_limit=True, rig=rig, takes_sensors=True)
    calibration, model = joint_model(args, joint)
    for plan in plans:
        check_sensors(joint, plan, controller, gains)
        from app.experiments.plans import parse_plan

        try:
            parsed = parse_plan(plan)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        check_limits(joint, parsed, model)
    stream = rig.noise_streams()[[j.name for j in rig.joints].index(joint.name)]
    return StudyJoint(joint.plant.model_dump(), model, calibration, stream, joint.angle_limit_rad)


def cmd_list(args: argparse.Namespace) -> int:
    from app.rigs.store import list_rigs

    entries = list_rigs(common.data_root(args.data_dir))
    if args.json:
        common.emit_json({"rigs": [{"name": e.name, "source": e.source, "path": str(e.path), "error": e.error,
                                    "joints": [j.name for j in e.rig.joints] if e.rig else []}
                                   for e in entries]})  # fmt: skip
        return 0
    from rich.table import Table

    table = Table(title="rigs")
    for col in ("name", "from", "joints", "description"):
        table.add_column(col, no_wrap=col == "name", overflow="fold")
    for e in entries:
        joints = ", ".join(j.name for j in e.rig.joints) if e.rig else "—"
        table.add_row(e.name, e.source, joints, e.rig.description if e.rig else f"unreadable: {e.error}")
    common.console().print(table)
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    from app.rigs.store import load_rig

    try:
        rig = load_rig(args.rig, common.data_root(args.data_dir), "NAME|FILE")
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        common.emit_json(rig.document())
        return 0
    import yaml

    common.echo(f"# softarm rig {rig.name}: every field written out; copy it to DATA_DIR/rigs/NAME.yaml and edit")
    common.echo(_with_units(yaml.safe_dump(rig.document(), sort_keys=False, allow_unicode=True)))
    return 0


def _with_units(text: str) -> str:
    """Each `key: number` line with its unit as a comment (from app.units, the one table)."""
    import re

    from app.units import unit_of

    out = []
    for line in text.rstrip().splitlines():
        m = re.fullmatch(r"\s*-?\s*([A-Za-z_][A-Za-z0-9_]*): (-?[0-9.eE+-]+)", line)
        unit = unit_of(m.group(1)) if m else ""
        out.append(f"{line}  # {unit}" if unit else line)
    return "\n".join(out)
