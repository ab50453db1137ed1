"""`softarm report`: reproduce the paper (experiments, figures, numbers) into a directory."""

from __future__ import annotations

import argparse

from app.cli import common


def register(commands: common.Commands) -> None:
    r = commands.add("report", "reproduce the paper: experiments, figures, numbers", parents=[common.SEED_PARENT])
    r.add_argument("--out", default="data/report", metavar="DIR",
                   help="the report's directory (created when missing; default: data/report)")  # fmt: skip
    r.set_defaults(func=cmd_report)


def cmd_report(args: argparse.Namespace) -> int:
    """Check the output directory and the data directory (its runs are catalogued there), then build
    with a progress bar on stderr."""
    from app.report.build import build_report, report_steps

    out = common.data_root(args.out, option="--out")  # a directory: missing is fine, a file is not
    common.data_root(None)  # the catalog the report's runs are saved in
    with common.progress_bar(disable=False) as bar:
        task = bar.add_task("report", total=report_steps())

        def advance(what: str, done: int, total: int) -> None:
            bar.update(task, completed=done, description=what)

        path = build_report(out, seed=args.seed, progress=advance)
    common.echo(f"report written to {path}")
    return 0
