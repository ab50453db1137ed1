"""`softarm runs list | show ID | export ID --format csv|hdf5`: the catalog from the terminal."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

from app.cli import common
from app.cli.common import UsageError

if TYPE_CHECKING:
    from app.experiments.catalog import Catalog, CatalogEntry


def register(commands: common.Commands) -> None:
    commands.add_group("runs", "the catalog of recorded runs", parents=[common.DATA_DIR])
    # --data-dir before or after the subcommand; SUPPRESS keeps a value given before it.
    leaf = argparse.ArgumentParser(add_help=False)
    leaf.add_argument("--data-dir", default=argparse.SUPPRESS, metavar="DIR", help=common.DATA_DIR_HELP)

    rl = commands.add("runs list", "the runs, newest first (sweep points left out)", parents=[leaf, common.JSON])
    rl.add_argument("--plan", default=None, help="only runs of this plan kind")
    rl.add_argument("--controller", default=None, help="only runs of this controller")
    common.add_number(rl, "--limit", common.COUNT, None, "at most this many runs")
    rl.add_argument("--sweep", default=None, help="only the points of this sweep (left out otherwise)")
    rl.add_argument("--joint", default=None, metavar="NAME", help="only the runs on this joint of a rig")
    rl.set_defaults(func=cmd_runs_list)

    rs = commands.add("runs show", "one run's catalog entry and metadata", parents=[leaf, common.JSON])
    rs.add_argument("run_id", metavar="RUN_ID")
    rs.set_defaults(func=cmd_runs_show)

    rx = commands.add("runs export", "one run's signals as CSV, or a copy of its HDF5 file", parents=[leaf])
    rx.add_argument("run_id", metavar="RUN_ID")
    rx.add_argument("--format", choices=["csv", "hdf5"], default="csv")
    rx.add_argument("--out", default=None, help="a new file to write (default: beside the run file)")
    rx.set_defaults(func=cmd_runs_export)


def row(e: CatalogEntry) -> dict[str, Any]:
    """A catalog entry as `runs list --json` prints it."""
    return {
        "run_id": e.run_id,
        "started_utc": e.started_utc,
        "plan_kind": e.plan_kind,
        "controller": e.controller,
        "status": e.status,
        "duration_s": e.duration_s,
        "seed": e.seed,
        "path": str(e.path),
        "joint": e.meta.joint,
        "metrics": e.metrics,
    }


def _catalog(args: argparse.Namespace) -> Catalog | None:
    """The data directory's catalog, or None where there is none yet (reading creates nothing)."""
    root = common.data_root(args.data_dir)
    from app.experiments.catalog import CATALOG_FILENAME, Catalog

    return Catalog(root) if (root / CATALOG_FILENAME).is_file() else None


def _entry(args: argparse.Namespace) -> CatalogEntry:
    catalog = _catalog(args)
    entry = catalog.get(args.run_id) if catalog is not None else None
    if entry is None:
        raise UsageError(f"run_id: no run {args.run_id!r} in {common.data_root(args.data_dir)}")
    return entry


def cmd_runs_list(args: argparse.Namespace) -> int:
    from app.report.tables import print_runs

    catalog = _catalog(args)
    entries = [] if catalog is None else catalog.list(plan_kind=args.plan, controller=args.controller,
                                                      limit=args.limit, sweep_id=args.sweep,
                                                      joint=args.joint)  # fmt: skip
    rows = [row(e) for e in entries]
    if args.json:
        common.emit_json(rows)
    else:
        print_runs(rows, common.console())
    return 0


def cmd_runs_show(args: argparse.Namespace) -> int:
    entry = _entry(args)
    common.emit_json({**row(entry), "meta": entry.meta.model_dump(mode="json")}, indent=None if args.json else 2)
    return 0


def cmd_runs_export(args: argparse.Namespace) -> int:
    from app.experiments.runfile import export_csv

    entry = _entry(args)
    if args.format == "csv":
        out = common.new_file(args.out) if args.out else common.new_file(str(entry.path.with_suffix(".csv")))
        export_csv(entry.path, out)
    elif args.out and Path(args.out).expanduser().resolve() != entry.path.resolve():
        out = common.new_file(args.out)
        shutil.copyfile(entry.path, out)
    else:
        out = entry.path  # the run file is the HDF5 export
    common.echo(str(out))
    return 0
