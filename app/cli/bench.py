"""`softarm bench sim | loop`: benchmarks that print figures (`bench sweep` and `bench api` join this group)."""

from __future__ import annotations

import argparse

from app.cli import common
from app.rt.control_main import DRIVERS

SECONDS = common.Number(0.1, 86_400.0, unit="s")
READERS = common.Number(0, 64, integer=True)


def register(commands: common.Commands) -> None:
    commands.add_group("bench", "benchmarks that print figures")
    bs = commands.add("bench sim", "simulator speed: one sine run, many runs, python-control peer",
                      parents=[common.JSON])  # fmt: skip
    common.add_number(bs, "--runs", common.COUNT, 1000, "varied-gain runs")
    bs.set_defaults(func=cmd_bench_sim)
    bl = commands.add("bench loop", "real-time loop timing, optionally with readers hammering the ring",
                      parents=[common.JSON])  # fmt: skip
    common.add_number(bl, "--seconds", SECONDS, 60.0, "how long the loop runs")
    common.add_number(bl, "--readers", READERS, 0, "processes reading the ring meanwhile")
    bl.add_argument("--driver", default="sim", choices=[d for d in DRIVERS if d != "mock"])
    bl.add_argument("--testbed-addr", default=None, metavar="HOST:PORT")
    bl.set_defaults(func=cmd_bench_loop)


def cmd_bench_sim(args: argparse.Namespace) -> int:
    from app.bench import bench_sim

    result = bench_sim(runs=args.runs, json_out=args.json)
    if args.json:
        common.emit_json(result)
    return 0


def cmd_bench_loop(args: argparse.Namespace) -> int:
    from app.rt.bench import bench_loop
    from app.rt.control_main import check_driver

    check_driver(args.driver, args.testbed_addr)
    result = bench_loop(args.seconds, args.readers, args.driver, args.testbed_addr)
    if args.json:
        common.emit_json(result)
    else:
        from app.report.tables import print_bench_loop

        print_bench_loop(result, common.console())
    return 0
