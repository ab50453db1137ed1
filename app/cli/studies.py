"""`softarm sweep`, `softarm robustness` and `softarm bench sweep`: many simulated runs, with progress."""

from __future__ import annotations

import argparse
import math
import re
from typing import Any

from app.cli import common
from app.cli.common import UsageError
from app.cli.rigs import RIG
from app.studies.choices import STUDY_PLANS

PARENTS = [common.CONTROLLER, common.PLAN_SET, common.EXECUTOR, RIG, common.JSON, common.DATA_DIR]


def register(commands: common.Commands) -> None:
    bs = commands.add("bench sweep", "N points of a 10 s sine: this machine's cores against a Dask LocalCluster",
                      parents=[common.JSON])  # fmt: skip
    common.add_number(bs, "--points", common.COUNT, 10_000, "points of the sweep")
    bs.add_argument("--no-dask", action="store_true", help="the local executor only")
    bs.set_defaults(func=cmd_bench_sweep)

    s = commands.add("sweep", "a grid or random sample of gains and plant parameters, on all cores or Dask",
                     parents=PARENTS)  # fmt: skip
    s.add_argument("--plan", default="sine", choices=STUDY_PLANS, metavar="PLAN",
                   help=f"one of: {', '.join(STUDY_PLANS)} (the paper's defaults)")  # fmt: skip
    s.add_argument("--grid", action="append", required=True, metavar="KEY=START:STOP:N",
                   help="a gain, a plant parameter, load_kg or seed; or KEY=a,b,c")  # fmt: skip
    common.add_number(s, "--random", common.POINTS, None, metavar="N",
                      help="N points sampled in the grid's ranges (Latin hypercube) instead of the grid")  # fmt: skip
    common.add_number(s, "--seed", common.SEED, 0, "seed of --random")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="a fixed gain for every point")
    s.add_argument("--analysis", action="store_true", help="also the Hurwitz verdict on each point's plant")
    s.add_argument("--sort", default="max_abs_error_rad", help="the metric the printed table ranks by")
    s.add_argument("--id", default=None, help="the sweep's id (default: a new one)")
    s.set_defaults(func=cmd_sweep)

    r = commands.add("robustness", "a metric over two plant parameters, with the stability boundary (PNG)",
                     parents=PARENTS)  # fmt: skip
    r.add_argument("--set", action="append", metavar="KEY=VALUE", help="a gain of the controller")
    r.add_argument("--plan", default="sine", choices=STUDY_PLANS, metavar="PLAN",
                   help=f"the plan each cell runs: {', '.join(STUDY_PLANS)}")  # fmt: skip
    r.add_argument("--x", default="J=0.005:0.045:15", metavar="KEY=START:STOP:N", help="a plant parameter")
    r.add_argument("--y", default="T_C=0.05:0.35:15", metavar="KEY=START:STOP:N", help="another one")
    r.add_argument("--metric", default="max_abs_error_rad", help="the metric mapped")
    r.add_argument("--out", default=None, help="a new PNG (default: the sweep's directory, map.png)")
    r.set_defaults(func=cmd_robustness)


def _study(args: argparse.Namespace, analysis: bool = False) -> Any:
    from app.cli.rigs import study_joint
    from app.studies.evaluate import Study

    plan = {"kind": args.plan, **common.parse_assignments(args.plan_set, "--plan-set")}
    gains = common.parse_assignments(args.set, "--set")
    on = study_joint(args, args.controller, [plan], gains)  # every point's plant over the joint's, its model known
    if on is None:
        return Study(args.controller, plan, gains, analysis=analysis)
    return Study(args.controller, plan, gains, analysis=analysis, model=on.model.model_dump(), plant=on.plant,
                 noise_stream=on.stream, limit_rad=on.limit_rad)  # fmt: skip


def cmd_sweep(args: argparse.Namespace) -> int:
    from app.experiments.runfile import RUN_ID_PATTERN
    from app.studies.points import points_from
    from app.studies.sweep import check_metric, run_sweep, validate

    study = _study(args, analysis=args.analysis)
    if args.id is not None and not re.fullmatch(RUN_ID_PATTERN, args.id):
        raise UsageError(f"--id: {args.id!r} is not a run id (letters, digits, . _ -)")
    try:
        check_metric(args.plan, args.sort, "--sort")
        points = points_from(args.grid, args.controller, args.random, args.seed)
        validate(study, points, args.executor)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    root = common.data_root(args.data_dir)
    if args.id is not None and (root / "sweeps" / args.id).exists():
        raise UsageError(f"--id: a sweep {args.id!r} exists in {root}; choose another")
    spec = {"grid": args.grid, "random": args.random, "seed": args.seed, "rig": args.rig, "joint": args.joint}
    from app.rt import lifeline

    lifeline.watch()  # started by the API server: stop when it dies (its workers die with this process)
    with common.progress_bar(args.json) as bar:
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
        common.emit_json(out)
        return 0
    from rich.table import Table

    from app.report.tables import fmt

    table = Table(title=f"sweep {result.sweep_id}: best 5 of {result.points} by {args.sort}")
    keys = [k for k in ranked[0] if k not in ("index",)][: 6 + len(args.grid)] if ranked else []
    for k in keys:
        table.add_column(k, justify="right")
    for row in ranked[:5]:
        table.add_row(*(fmt(row.get(k)) for k in keys))
    common.console().print(table)
    common.echo(f"{result.points} points in {result.wall_s:.1f} s ({result.per_point_ms:.1f} ms each, "
                f"{args.executor}); summary: {result.directory / 'summary.csv'}")  # fmt: skip
    return 0


def _key(v: Any) -> float:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) else math.inf


def cmd_robustness(args: argparse.Namespace) -> int:
    import numpy as np

    from app.report.tables import fmt
    from app.studies.points import parse_axis
    from app.studies.robustness import map_points, plot_map, robustness_map
    from app.studies.sweep import check_metric, validate

    study = _study(args, analysis=True)
    try:
        x, y = parse_axis(args.x, args.controller), parse_axis(args.y, args.controller)
        check_metric(args.plan, args.metric, "--metric")  # named as the option (map_points says "metric")
        validate(study, map_points(study, x, y, args.metric), args.executor)  # what run_sweep will run
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    out_png = common.new_file(args.out) if args.out else None
    root = common.data_root(args.data_dir)
    n = len(x.values) * len(y.values)
    try:
        with common.progress_bar(args.json) as bar:
            task = bar.add_task(f"{n} cells ({args.executor})", total=n)
            m = robustness_map(study, x, y, args.metric, root, args.executor, args.workers,
                               progress=lambda k: bar.advance(task, k))  # fmt: skip
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    out = out_png or m.sweep.directory / "map.png"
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
        common.emit_json(result)
    else:
        common.echo(f"{n} cells, {m.unstable_cells} unstable by the analysis; {args.metric} "
                    f"{fmt(result['metric_min'])}–{fmt(result['metric_max'])}; map: {out}")  # fmt: skip
    return 0


def cmd_bench_sweep(args: argparse.Namespace) -> int:
    from app.studies.bench import bench_sweep

    total = args.points * (1 if args.no_dask else 2)
    with common.progress_bar(args.json) as bar:
        task = bar.add_task(f"{args.points} points, local{'' if args.no_dask else ' then Dask'}", total=total)
        r = bench_sweep(args.points, dask=not args.no_dask, progress=lambda n: bar.advance(task, n))
    if args.json:
        common.emit_json(r)
        return 0
    loc = r["local"]
    common.echo(f"{r['points']} points ({r['plan']}) on {r['cores']} cores: {loc['wall_s']:.1f} s, "
                f"{loc['per_point_ms']:.2f} ms per point (target: 10 000 in ≤ 180 s); summary and catalog "
                f"{loc['write_s']:.1f} s")  # fmt: skip
    if "dask" in r:
        d = r["dask"]
        common.echo(f"Dask LocalCluster ({r['cores']} workers): {d['wall_s']:.1f} s, {d['ratio_to_local']:.2f}× "
                    f"local (target ≤ 1.2×); same results: {d['same_results']}")  # fmt: skip
    return 0
