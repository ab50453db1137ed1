"""`softarm bench sim | loop`: benchmarks that print figures (`bench sweep` and `bench api` join this group)."""

from __future__ import annotations

import argparse
from typing import Any

from app.cli import common
from app.rt.control_main import DRIVERS

SECONDS = common.Number(0.1, 86_400.0, unit="s")
READERS = common.Number(0, 64, integer=True)
RIGS = common.Number(1, 100, integer=True)


def register(commands: common.Commands) -> None:
    commands.add_group("bench", "benchmarks that print figures")
    bs = commands.add("bench sim", "simulator speed: one sine run, many runs, python-control peer",
                      parents=[common.JSON])  # fmt: skip
    common.add_number(bs, "--runs", common.COUNT, 1000, "varied-gain runs")
    bs.set_defaults(func=cmd_bench_sim)
    bl = commands.add("bench loop", "real-time loop timing, optionally with readers hammering the ring",
                      parents=[common.JSON, common.CONTROLLER])  # fmt: skip
    common.add_number(bl, "--seconds", SECONDS, 60.0, "how long the loop runs")
    common.add_number(bl, "--readers", READERS, 0, "processes reading the ring meanwhile")
    bl.add_argument("--driver", default="sim", choices=[d for d in DRIVERS if d != "mock"])
    bl.add_argument("--testbed-addr", default=None, metavar="HOST:PORT",
                    help="the testbed's address (default with --driver testbed: an emulator the bench starts, "
                         "which reports what the device saw)")  # fmt: skip
    bl.add_argument("--moving", action="store_true",
                    help="the (first) joint follows the paper's sine, up to an hour (default: it rests)")  # fmt: skip
    bl.add_argument(
        "--rig",
        default=None,
        metavar="NAME|FILE",
        help="every joint of this rig in the loop (softarm rigs; default: the paper's one joint)",
    )
    bl.add_argument("--joints", default=None, metavar="N[,N...]",
                    help="a run per N, each a rig of N copies of the rig's first joint: the cost per joint, "
                         "each beside its bare loop (e.g. 1,2,6)")  # fmt: skip
    bl.add_argument("--data-dir", default=None, metavar="DIR", help=common.DATA_DIR_HELP)
    bl.set_defaults(func=cmd_bench_loop)
    bi = commands.add("bench identify", "fit time of a 30 s multisine; hidden rigs recovered",
                      parents=[common.JSON])  # fmt: skip
    common.add_number(bi, "--rigs", RIGS, 3, "hidden rigs (A, B, D, T_C, J within ±30 %)")
    common.add_number(bi, "--repeat", RIGS, 3, "timed fits (the median is reported)")
    bi.set_defaults(func=cmd_bench_identify)
    bb = commands.add("bench bringup", "hidden rigs: the paper's model against identify + tune, on the demands",
                      parents=[common.JSON])  # fmt: skip
    common.add_number(bb, "--rigs", RIGS, 3, "hidden rigs (A, B, D, T_C, J within ±30 %)")
    common.add_number(bb, "--budget", common.Number(10, 100_000, integer=True), 400, "tune's candidates per rig")
    bb.set_defaults(func=cmd_bench_bringup)
    ba = commands.add("bench adaptive", "the fixed and the adaptive PI-MBPI over tune's scenarios, on the demands",
                      parents=[common.JSON])  # fmt: skip
    common.add_number(ba, "--spread", common.Number(0.0, 0.45), 0.2, "the actuator's A, B spread (± fraction)")
    ba.set_defaults(func=cmd_bench_adaptive)
    bc = commands.add("bench cli", "the command line's own time: --help, a usage error, a headless experiment, "
                      "each as a fresh process", parents=[common.JSON])  # fmt: skip
    common.add_number(bc, "--repeats", common.Number(1, 100, integer=True), 7, "runs of each (the median is reported)")
    bc.add_argument("--tree", default=None, metavar="DIR",
                    help="another checkout's code, timed with this Python (before and after, one run)")  # fmt: skip
    bc.set_defaults(func=cmd_bench_cli)


def cmd_bench_sim(args: argparse.Namespace) -> int:
    from app.bench import bench_sim

    result = bench_sim(runs=args.runs, json_out=args.json)
    if args.json:
        common.emit_json(result)
    return 0


def cmd_bench_loop(args: argparse.Namespace) -> int:
    from app.rt.control_main import check_driver

    if args.driver != "testbed" or args.testbed_addr is not None:
        check_driver(args.driver, args.testbed_addr)
    counts = joint_counts(args.joints)
    rig = None
    if args.rig is not None or counts:
        from app.cli.rigs import the_rig

        rig = the_rig(args)
        if args.driver == "testbed" and (len(rig.joints) > 1 or any(n > 1 for n in counts)):
            raise common.UsageError("--rig: the testbed's link carries one joint (its protocol's version 1): "
                                    "bench a rig of many on the simulator (--driver sim)")  # fmt: skip
    from app.rt.bench import bench_loop, rig_of_n

    if counts:
        assert rig is not None
        results = []
        with common.steps("bench loop", len(counts)) as step:
            for n in counts:
                step(f"{n} joint{'s' if n > 1 else ''}")
                one = bench_loop(args.seconds, args.readers, args.driver, args.testbed_addr,
                                 controller=args.controller, moving=args.moving, rig=rig_of_n(rig, n))  # fmt: skip
                results.append(one)
        if args.json:
            common.emit_json({"runs": results})
        else:
            from app.report.tables import print_bench_loop_joints

            print_bench_loop_joints(results, common.console())
        return 0
    result = bench_loop(args.seconds, args.readers, args.driver, args.testbed_addr, controller=args.controller,
                        moving=args.moving, rig=rig)  # fmt: skip
    if args.json:
        common.emit_json(result)
    else:
        from app.report.tables import print_bench_loop

        print_bench_loop(result, common.console())
    return 0


def joint_counts(text: str | None) -> list[int]:
    """--joints N[,N...] as counts (1–12 each); UsageError naming the option."""
    if text is None:
        return []
    from app.rigs.model import MAX_JOINTS

    try:
        counts = [int(part) for part in text.split(",")]
    except ValueError:
        counts = []
    if not counts or any(not 1 <= n <= MAX_JOINTS for n in counts):
        raise common.UsageError(f"--joints: joint counts 1–{MAX_JOINTS}, comma-separated (got {text!r})")
    return counts


def cmd_bench_identify(args: argparse.Namespace) -> int:
    from app.ident.bench import bench_identify

    with common.steps("bench identify", args.rigs + 1) as step:
        result = bench_identify(args.rigs, args.repeat, progress=step)
    if args.json:
        common.emit_json(result)
        return 0
    from rich.table import Table

    table = Table(title="hidden rigs: recovered / hidden, error %")
    table.add_column("rig")
    names = list(result["rigs"][0]["hidden"]) if result["rigs"] else []
    for n in names:
        table.add_column(n, justify="right")
    table.add_column("validation fit %", justify="right")
    for row in result["rigs"]:
        cells = [f"{row['recovered'][n]:.4g} / {row['hidden'][n]:.4g} ({row['error_pct'][n]:+.1f})" for n in names]
        table.add_row(str(row["rig"]), *cells, f"{row['validation_fit_pct']:.1f}")
    console = common.console()
    console.print(table)
    console.print(f"fit of a 30 s multisine: {result['fit_30s_multisine_s']:.2f} s (median of {args.repeat}); "
                  f"the identification sequence takes {result['sequence_rig_time_s']:.1f} s of rig time")  # fmt: skip
    return 0


def cmd_bench_bringup(args: argparse.Namespace) -> int:
    from app.ident.bench import bench_bringup

    with common.steps("bench bringup", 3 * args.rigs) as step:
        result = bench_bringup(args.rigs, args.budget, progress=step)
    if args.json:
        common.emit_json(result)
        return 0
    from rich.table import Table

    table = Table(title="the demands on hidden rigs: paper's model | identified model | identified and tuned")
    for col in ("rig", "step overshoot %", "load overshoot %", "sine max error (PID-ZN/3), rad", "all met"):
        table.add_column(col, justify="right")

    setups = ("paper_model", "calibrated_preset", "calibrated")

    def cell(row: dict[str, Any], key: str, digits: int) -> str:
        values = [row[s][key] for s in setups]
        if key == "meets_demands":
            return " | ".join("yes" if v else "no" for v in values)
        return " | ".join("—" if v is None else f"{v:.{digits}f}" for v in values)

    for row in result["rigs"]:
        third = f" ({row['calibrated']['sine_max_error_pid_zn_rad'] / 3:.4f})"
        table.add_row(str(row["rig"]), cell(row, "step_overshoot_pct", 1), cell(row, "load_overshoot_pct", 1),
                      cell(row, "sine_max_error_rad", 4) + third, cell(row, "meets_demands", 0))  # fmt: skip
    common.console().print(table)
    return 0


def cmd_bench_adaptive(args: argparse.Namespace) -> int:
    from app.studies.adaptive import LAWS, bench_adaptive
    from app.studies.tune import scenarios

    with common.steps("bench adaptive", len(scenarios(args.spread)) + 1) as step:
        result = bench_adaptive(args.spread, progress=step)
    if args.json:
        common.emit_json(result)
        return 0
    from rich.table import Table

    table = Table(title=f"the demands over tune's scenarios (A, B ±{100 * args.spread:g} %): fixed | adaptive PI-MBPI")
    for col in ("scenario", "plan", "overshoot %", "rise time s (bound)", "max error rad (bound)", "met"):
        table.add_column(col, justify="right")

    def num(v: float | None, digits: int) -> str:
        return "—" if v is None else f"{v:.{digits}f}"

    for row in result["rows"]:
        a, b = (row[law] for law in LAWS)
        bound = a.get("rise_bound_s") if row["plan"] != "sine" else a.get("bound_rad")
        table.add_row(row["scenario"], row["plan"], f"{num(a['overshoot_pct'], 1)} | {num(b['overshoot_pct'], 1)}",
                      f"{num(a['rise_time_s'], 3)} | {num(b['rise_time_s'], 3)}"
                      + (f" ({num(bound, 3)})" if row["plan"] != "sine" else ""),
                      f"{num(a['max_abs_error_rad'], 4)} | {num(b['max_abs_error_rad'], 4)}"
                      + (f" ({num(bound, 4)})" if row["plan"] == "sine" else ""),
                      f"{'yes' if a['met'] else 'no'} | {'yes' if b['met'] else 'no'}")  # fmt: skip
    console = common.console()
    console.print(table)
    console.print(" · ".join(f"{law}: {result['met'][law]} of {result['cases']} met" for law in LAWS))
    return 0


def cmd_bench_cli(args: argparse.Namespace) -> int:
    from pathlib import Path

    from app.cli.startup import CASES, bench_cli

    tree = None
    if args.tree is not None:
        tree = Path(args.tree).expanduser()
        if not (tree / "backend" / "cli.py").is_file():
            raise common.UsageError(f"--tree: {tree} is not a softarm checkout (no backend/cli.py in it)")
    with common.steps("bench cli", len(CASES) * args.repeats) as step:
        result = bench_cli(args.repeats, tree, progress=lambda: step("bench cli"))
    if args.json:
        common.emit_json(result)
        return 0
    for row in result["cases"]:
        target = f" (target ≤ {row['target_s']:g} s)" if row["target_s"] is not None else ""
        common.echo(f"{row['case']}: {row['median_s']:.3f} s median of {result['repeats']}, "
                    f"min {row['min_s']:.3f} s{target}")  # fmt: skip
    return 0


def probe_words(where: str, probe: dict[str, float], outer: bool = False) -> str:
    """A wake probe's figures (app.rt.bench.WakeProbe) as one line: the machine's, in the same run;
    `outer`: beside the loop, whose outer ticks are one in ten."""
    late = f"{probe['late_over_period']:.0f} of {probe['ticks']:.0f} a period late"
    if outer:
        late += f" ({probe['late_over_period'] / 10:.0f} expected at outer ticks)"
    above = "one priority above" if probe.get("fifo") else "at a normal priority: no SCHED_FIFO here"
    return (f"a bare wake-up on {where} meanwhile, {above} (the machine's): p99.9 {probe['p999']:.0f} µs, "
            f"max {probe['max']:.0f} µs, {late}")  # fmt: skip
