"""`softarm sweep` (and the studies' other commands): parse, run with progress, print or --json."""

from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from app.control.gains import PRESETS
from app.experiments.plans import PLAN_KINDS
from app.report.tables import fmt

_err = Console(stderr=True)


def progress_bar(disable: bool) -> Progress:
    """A bar on stderr (stdout stays one JSON object with --json)."""
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                    console=_err, transient=True, disable=disable)  # fmt: skip


def add_commands(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    bench = next(a for a in sub.choices["bench"]._actions if isinstance(a, argparse._SubParsersAction))
    bs = bench.add_parser("sweep", help="N points of a 10 s sine: this machine's cores against a Dask LocalCluster")
    bs.add_argument("--points", type=int, default=10_000)
    bs.add_argument("--no-dask", action="store_true", help="the local executor only")
    bs.add_argument("--json", action="store_true")
    bs.set_defaults(func=cmd_bench_sweep)
    s = sub.add_parser("sweep", help="a grid or random sample of gains and plant parameters, on all cores or Dask")
    s.add_argument("--controller", default="pi-mbpi", help=f"one of: {', '.join(PRESETS)}")
    s.add_argument("--plan", default="sine", help=f"one of: {', '.join(PLAN_KINDS)} (the paper's defaults)")
    s.add_argument("--plan-set", action="append", metavar="KEY=VALUE", help="a plan field, e.g. duration_s=5")
    s.add_argument("--grid", action="append", required=True, metavar="KEY=START:STOP:N",
                   help="a gain, a plant parameter, load_kg or seed; or KEY=a,b,c")  # fmt: skip
    s.add_argument("--random", type=int, default=None, metavar="N",
                   help="N points sampled within the grid's ranges (Latin hypercube) instead of the grid")  # fmt: skip
    s.add_argument("--seed", type=int, default=0, help="seed of --random")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="a fixed gain for every point")
    s.add_argument("--executor", default="local", help="local (every core) or dask://HOST:PORT")
    s.add_argument("--workers", type=int, default=None, help="local: processes (default: one per core)")
    s.add_argument("--analysis", action="store_true", help="also the Hurwitz verdict on each point's plant")
    s.add_argument("--sort", default="max_abs_error_rad", help="the metric the printed table ranks by")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--data-dir", default=None, help="default: $SOFTARM_DATA_DIR or ./data")
    s.add_argument("--id", default=None, help="the sweep's id (default: a new one)")
    s.set_defaults(func=cmd_sweep)

    r = sub.add_parser("robustness", help="a metric over two plant parameters, with the stability boundary (PNG)")
    r.add_argument("--controller", default="pi-mbpi", help=f"one of: {', '.join(PRESETS)}")
    r.add_argument("--set", action="append", metavar="KEY=VALUE", help="a gain of the controller")
    r.add_argument("--plan", default="sine", help="the plan each cell runs (the paper's defaults)")
    r.add_argument("--plan-set", action="append", metavar="KEY=VALUE", help="a plan field, e.g. duration_s=5")
    r.add_argument("--x", default="J=0.005:0.045:15", metavar="KEY=START:STOP:N", help="a plant parameter")
    r.add_argument("--y", default="T_C=0.05:0.35:15", metavar="KEY=START:STOP:N", help="another one")
    r.add_argument("--metric", default="max_abs_error_rad", help="the metric mapped")
    r.add_argument("--out", default=None, help="the PNG (default: the sweep's directory, map.png)")
    r.add_argument("--executor", default="local", help="local (every core) or dask://HOST:PORT")
    r.add_argument("--workers", type=int, default=None)
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.add_argument("--data-dir", default=None, help="default: $SOFTARM_DATA_DIR or ./data")
    r.set_defaults(func=cmd_robustness)


def _study_from(args: argparse.Namespace) -> tuple[Any, list[dict[str, Any]], dict[str, Any]]:
    from app.cli import UsageError, parse_assignments
    from app.studies.evaluate import Study
    from app.studies.points import points_from

    if args.plan not in PLAN_KINDS or args.plan == "critical-gain":
        allowed = [k for k in PLAN_KINDS if k != "critical-gain"]
        raise UsageError(f"--plan: unknown {args.plan!r}; allowed: {', '.join(allowed)}")
    try:
        points = points_from(args.grid, args.controller, args.random, args.seed)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    plan = {"kind": args.plan, **parse_assignments(args.plan_set, "--plan-set")}
    study = Study(args.controller, plan, parse_assignments(args.set, "--set"), analysis=args.analysis)
    spec = {"grid": args.grid, "random": args.random, "seed": args.seed}
    return study, points, spec


def cmd_sweep(args: argparse.Namespace) -> int:
    from app.cli import UsageError
    from app.experiments.catalog import data_dir
    from app.experiments.runfile import RUN_ID_PATTERN
    from app.studies.sweep import run_sweep, validate

    study, points, spec = _study_from(args)
    if args.id is not None and not re.match(RUN_ID_PATTERN, args.id):
        raise UsageError(f"--id: {args.id!r} is not a run id (letters, digits, . _ -)")
    try:
        validate(study, points)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    root = Path(args.data_dir).resolve() if args.data_dir else data_dir()
    with progress_bar(args.json) as bar:
        task = bar.add_task(f"{len(points)} points ({args.executor})", total=len(points))
        result = run_sweep(study, points, root, args.executor, args.workers,
                           progress=lambda n: bar.advance(task, n), spec=spec, sweep_id=args.id)  # fmt: skip
    ranked = sorted(result.rows, key=lambda r: _key(r.get(args.sort)))
    out = {
        "sweep_id": result.sweep_id,
        "points": result.points,
        "wall_s": result.wall_s,
        "per_point_ms": result.per_point_ms,
        "executor": result.executor,
        "summary": str(result.directory / "summary.csv"),
        "best": ranked[:5],
    }
    if args.json:
        print(json.dumps(out, allow_nan=False, default=str))
        return 0
    table = Table(title=f"sweep {result.sweep_id}: best 5 of {result.points} by {args.sort}")
    keys = [k for k in ranked[0] if k not in ("index",)][: 6 + len(args.grid)] if ranked else []
    for k in keys:
        table.add_column(k, justify="right")
    for row in ranked[:5]:
        table.add_row(*(fmt(row.get(k)) for k in keys))
    Console().print(table)
    print(f"{result.points} points in {result.wall_s:.1f} s ({result.per_point_ms:.1f} ms each, {args.executor}); "
          f"summary: {result.directory / 'summary.csv'}")  # fmt: skip
    return 0


def _key(v: Any) -> float:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) else math.inf


def cmd_robustness(args: argparse.Namespace) -> int:
    from app.cli import UsageError, parse_assignments
    from app.experiments.catalog import data_dir
    from app.studies.evaluate import Study
    from app.studies.points import parse_axis
    from app.studies.robustness import plot_map, robustness_map
    from app.studies.sweep import validate

    try:
        x, y = parse_axis(args.x, args.controller), parse_axis(args.y, args.controller)
        study = Study(args.controller, {"kind": args.plan, **parse_assignments(args.plan_set, "--plan-set")},
                      parse_assignments(args.set, "--set"))  # fmt: skip
        validate(study, [{x.key: x.low, y.key: y.low}, {x.key: x.high, y.key: y.high}])
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    root = Path(args.data_dir).resolve() if args.data_dir else data_dir()
    n = len(x.values) * len(y.values)
    try:
        with progress_bar(args.json) as bar:
            task = bar.add_task(f"{n} cells ({args.executor})", total=n)
            m = robustness_map(study, x, y, args.metric, root, args.executor, args.workers,
                               progress=lambda k: bar.advance(task, k))  # fmt: skip
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    out = Path(args.out) if args.out else m.sweep.directory / "map.png"
    plot_map(m, out, f"{args.controller}: {args.metric} ({args.plan}), stability boundary from the analysis")
    finite = m.values[np.isfinite(m.values)]
    result = {
        "sweep_id": m.sweep.sweep_id,
        "png": str(out),
        "cells": n,
        "unstable_cells": m.unstable_cells,
        "metric": args.metric,
        "metric_min": float(finite.min()) if finite.size else None,
        "metric_max": float(finite.max()) if finite.size else None,
        "boundary": m.damping is not None and bool(np.nanmin(m.damping) < 0 < np.nanmax(m.damping)),
        "wall_s": m.sweep.wall_s,
    }
    if args.json:
        print(json.dumps(result, allow_nan=False))
    else:
        print(f"{n} cells, {m.unstable_cells} unstable by the analysis; {args.metric} "
              f"{fmt(result['metric_min'])}–{fmt(result['metric_max'])}; map: {out}")  # fmt: skip
    return 0


def cmd_bench_sweep(args: argparse.Namespace) -> int:
    from app.cli import UsageError
    from app.studies.bench import bench_sweep

    if args.points < 1:
        raise UsageError("--points: at least 1")
    total = args.points * (1 if args.no_dask else 2)
    with progress_bar(args.json) as bar:
        task = bar.add_task(f"{args.points} points, local{'' if args.no_dask else ' then Dask'}", total=total)
        r = bench_sweep(args.points, dask=not args.no_dask, progress=lambda n: bar.advance(task, n))
    if args.json:
        print(json.dumps(r))
        return 0
    loc = r["local"]
    print(f"{r['points']} points ({r['plan']}) on {r['cores']} cores: {loc['wall_s']:.1f} s, "
          f"{loc['per_point_ms']:.2f} ms per point (target: 10 000 in ≤ 180 s); summary and catalog "
          f"{loc['write_s']:.1f} s")  # fmt: skip
    if "dask" in r:
        d = r["dask"]
        print(f"Dask LocalCluster ({r['cores']} workers): {d['wall_s']:.1f} s, {d['ratio_to_local']:.2f}× local "
              f"(target ≤ 1.2×); same results: {d['same_results']}")  # fmt: skip
    return 0
