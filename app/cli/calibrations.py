"""`softarm calibrations list | show ID`: the calibration profiles in the data directory."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from app.cli import common
from app.cli.common import UsageError

if TYPE_CHECKING:
    from app.ident.profiles import CalibrationProfile
    from drivers.params import JointParams

CALIBRATION = argparse.ArgumentParser(add_help=False)
CALIBRATION.add_argument(
    "--calibration", default=None, metavar="ID", help="the controller-side model of this calibration profile"
)


def register(commands: common.Commands) -> None:
    commands.add_group("calibrations", "calibration profiles (from softarm identify --save)", parents=[common.DATA_DIR])
    leaf = argparse.ArgumentParser(add_help=False)
    leaf.add_argument("--data-dir", default=argparse.SUPPRESS, metavar="DIR", help=common.DATA_DIR_HELP)
    cl = commands.add("calibrations list", "the profiles, newest first", parents=[leaf, common.JSON])
    cl.set_defaults(func=cmd_list)
    cs = commands.add("calibrations show", "one profile: parameters, fit, source runs", parents=[leaf, common.JSON])
    cs.add_argument("profile_id", metavar="ID")
    cs.add_argument("--png", default=None, metavar="FILE",
                    help="also draw the model against each of the profile's runs as recorded (a new file)")  # fmt: skip
    cs.set_defaults(func=cmd_show)


def profile_model(profile_id: str | None, data_dir: str | None, base: JointParams | None = None,
                  option: str = "--calibration") -> JointParams | None:  # fmt: skip
    """--calibration ID (or a rig joint's `calibration`: `option`) as the controller-side model (None
    without one); UsageError naming the option."""
    if profile_id is None:
        return base
    from app.ident.profiles import load_profile

    try:
        return load_profile(common.data_root(data_dir), profile_id, option).model
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def cmd_list(args: argparse.Namespace) -> int:
    from app.ident.profiles import list_profiles, profile_summary

    profiles = list_profiles(common.data_root(args.data_dir))
    if args.json:
        common.emit_json({"calibrations": [profile_summary(p) for p in profiles]})
        return 0
    from rich.table import Table

    table = Table(title="calibration profiles")
    for col in ("id", "rig", "created (UTC)", "runs", "validation fit %"):  # an id is copied whole: never broken
        table.add_column(col, no_wrap=col in ("id", "created (UTC)"), overflow="fold")
    for p in profiles:
        val = (p.validation_fit_pct or {}).get("angle_rad")
        table.add_row(p.id, p.rig, p.created_utc, str(len(p.runs)), "—" if val is None else f"{val:.1f}")
    common.console().print(table)
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    from app.ident.profiles import load_profile

    root = common.data_root(args.data_dir)
    png = common.new_file(args.png, "--png") if args.png is not None else None
    try:
        profile = load_profile(root, args.profile_id, "ID")
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if png is not None:
        _draw_profile(root, profile, png)
    if args.json:
        common.emit_json(profile.model_dump(mode="json"))
        return 0
    common.console().print_json(profile.model_dump_json())
    return 0


def _draw_profile(root: Path, profile: CalibrationProfile, png: Path) -> None:
    """The PNG of the profile's model against its runs; a run no longer readable is said on stderr."""
    from app.ident.plot import write_png
    from app.ident.response import profile_curves

    curves, missing = profile_curves(root, profile)
    for line in missing:
        common.echo_err(f"softarm: warning: {line}")
    if not curves:
        raise UsageError(f"--png: none of profile {profile.id}'s runs can be read; nothing to draw")
    write_png(curves, profile.static_map, png)
    common.echo_err(f"plot: {png}")
