"""`softarm report`: reproduce the paper (experiments, figures, numbers) into a directory."""

from __future__ import annotations

import argparse

from app.cli import common


def register(commands: common.Commands) -> None:
    r = commands.add("report", "reproduce the paper: experiments, figures, numbers", parents=[common.SEED_PARENT])
    r.add_argument("--out", default=None, metavar="DIR",
                   help="the report's directory (created when missing; default: data/report, or "
                        "data/report/campaign-ID with --campaign)")  # fmt: skip
    r.add_argument("--campaign", default=None, metavar="ID",
                   help="report a campaign of the queue instead: each item's metrics over its repeats, its runs, "
                        "an overlay per plan (from the data directory; no server needed)")  # fmt: skip
    r.set_defaults(func=cmd_report)


def cmd_report(args: argparse.Namespace) -> int:
    """Check the output directory and the data directory (its runs are catalogued there), then build
    with a progress bar on stderr."""
    from app.report.build import build_report, report_steps

    if args.campaign is not None:
        return _campaign(args)
    out = common.data_root(args.out or "data/report", option="--out")  # a directory: missing is fine, a file is not
    common.data_root(None)  # the catalog the report's runs are saved in
    with common.progress_bar(disable=False) as bar:
        task = bar.add_task("report", total=report_steps())

        def advance(what: str, done: int, total: int) -> None:
            bar.update(task, completed=done, description=what)

        path = build_report(out, seed=args.seed, progress=advance)
    common.echo(f"report written to {path}")
    return 0


def _campaign(args: argparse.Namespace) -> int:
    import re

    from app.report.campaign import campaign_report

    if not re.fullmatch(r"C[0-9]{8}T[0-9]{6}Z-[0-9a-f]{8}", args.campaign):
        raise common.UsageError(f"--campaign: a campaign id as softarm queue add printed it, "
                                f"C<time>-<8 hex> (got {args.campaign[:80]!r})")  # fmt: skip
    root = common.data_root(None)
    out = common.data_root(args.out or str(root / "report" / f"campaign-{args.campaign}"), option="--out")
    with common.progress_bar(disable=False) as bar:
        task = bar.add_task("campaign report", total=None)

        def advance(what: str, done: int, total: int) -> None:
            bar.update(task, completed=done, total=total, description=what)

        try:
            path = campaign_report(root, args.campaign, out, progress=advance)
        except ValueError as exc:
            raise common.UsageError(str(exc)) from None
    common.echo(f"campaign report written to {path}")
    return 0
