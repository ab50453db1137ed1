"""`softarm runs list | show ID | export ID --format csv|hdf5`: the catalog from the terminal."""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path
from typing import Any

from app.experiments.catalog import Catalog, CatalogEntry
from app.experiments.runfile import export_csv


def _row(e: CatalogEntry) -> dict[str, Any]:
    return {
        "run_id": e.run_id,
        "started_utc": e.started_utc,
        "plan_kind": e.plan_kind,
        "controller": e.controller,
        "status": e.status,
        "duration_s": e.duration_s,
        "seed": e.seed,
        "path": str(e.path),
        "metrics": e.metrics,
    }


def run(args: argparse.Namespace) -> int:
    """Dispatch the runs subcommands; an unknown run id exits with status 2."""
    from app.cli import UsageError
    from app.report.tables import print_runs

    catalog = Catalog(Path(args.data_dir) if args.data_dir else None)
    if args.runs_command == "list":
        entries = catalog.list(plan_kind=args.plan, controller=args.controller, limit=args.limit, sweep_id=args.sweep)
        rows = [_row(e) for e in entries]
        if args.json:
            print(json.dumps(rows))
        else:
            print_runs(rows)
        return 0
    entry = catalog.get(args.run_id)
    if entry is None:
        raise UsageError(f"run_id: no run {args.run_id!r} in {catalog.root}")
    if args.runs_command == "show":
        data = {**_row(entry), "meta": entry.meta.model_dump(mode="json")}
        print(json.dumps(data, indent=None if args.json else 2))
        return 0
    if args.format == "csv":
        out = Path(args.out) if args.out else entry.path.with_suffix(".csv")
        export_csv(entry.path, out)
    else:
        out = Path(args.out) if args.out else entry.path
        if out.resolve() != entry.path.resolve():
            shutil.copyfile(entry.path, out)
    print(str(out), file=sys.stdout)
    return 0
