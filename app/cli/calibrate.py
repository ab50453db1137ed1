"""`softarm calibrate`: the identification sequence run live through the server, fitted, saved.

It talks to the running server (`softarm run`, `softarm serve`) as the panel does: it takes the
lease, starts POST /api/calibration/sequence, follows its progress, and prints identify's object
with the new profile's id. One implementation of the sequence: the server's.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

from app.cli import common, server
from app.cli.common import UsageError

HOLDER = "softarm calibrate"
POLL_S = 0.25


def register(commands: common.Commands) -> None:
    c = commands.add("calibrate", "run the identification sequence live, fit the model, save a profile",
                     parents=[common.JSON, server.URL, server.FORCE])  # fmt: skip
    c.add_argument("--rig", default="rig", help="the rig's name in the profile (letters, digits, . _ -)")
    c.add_argument("--apply", action="store_true", help="put the new profile in force (through the stability gate)")
    c.add_argument("--quick", action="store_true", help="a short sequence (about 20 s of rig time, not 85 s)")
    c.add_argument("--joint", default=None, metavar="NAME",
                   help="the live rig's joint to calibrate, the others holding (default: its first)")  # fmt: skip
    c.set_defaults(func=cmd_calibrate)


def cmd_calibrate(args: argparse.Namespace) -> int:
    import re

    from app.ident.profiles import RIG_PATTERN

    if not re.match(RIG_PATTERN, args.rig):
        raise UsageError(
            f"--rig: letters, digits, '.', '_' and '-', at most 64, not starting with . _ - (got {args.rig!r})"
        )
    from app.settings import load_settings

    with server.connect(args.url, "calibrate") as http, server.leased(http, HOLDER, force=args.force) as lease:
        return _follow(http, lease, args, load_settings().lease_s)


def _follow(http: Any, lease: dict[str, str], args: argparse.Namespace, lease_s: float) -> int:
    params = {"joint": args.joint} if args.joint is not None else {}
    r = http.post("/api/calibration/sequence", headers=lease, params=params,
                  json={"rig": args.rig, "apply": args.apply, "quick": args.quick})  # fmt: skip
    if r.status_code == 422 and args.joint is not None and server.detail(r).startswith("joint:"):
        raise UsageError(f"--{server.detail(r)}")  # the live rig has no joint of that name
    if r.status_code != 202:
        raise UsageError(f"calibration: {server.detail(r)}")
    renewed = time.monotonic()
    job: dict[str, Any] = r.json()
    try:
        with common.progress_bar(disable=False) as bar:
            task = bar.add_task("calibration", total=1000)
            while job["status"] == "running":
                time.sleep(POLL_S)
                if time.monotonic() - renewed > lease_s / 3:  # the lease stays ours while the rig runs
                    http.post("/api/lease", headers=lease, json={"holder": HOLDER})
                    renewed = time.monotonic()
                job = http.get("/api/calibration/sequence").json()
                bar.update(task, completed=int(1000 * job["progress"]),
                           description=f"{job['stage'] or 'starting'} ({job['step']}/{job['steps']})")  # fmt: skip
    except KeyboardInterrupt:
        http.delete("/api/calibration/sequence", headers=lease)
        raise
    if job["status"] != "completed":
        common.echo_err(f"softarm: calibration {job['status']}: {job['error']}")
        return 1
    out = {**(job["result"] or {}), "profile_id": job["profile_id"], "applied": job["applied"],
           "run_ids": job["run_ids"]}  # fmt: skip
    if args.json:
        common.emit_json(out)
    else:
        from app.cli.identify import print_identification

        print_identification(out)
        if job["applied"]:
            common.echo(f"profile {job['profile_id']} is in force")
    return 0
