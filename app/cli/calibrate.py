"""`softarm calibrate`: the identification sequence run live through the server, fitted, saved.

It talks to the running server (`softarm run`, `softarm serve`) as the panel does: it takes the
lease, starts POST /api/calibration/sequence, follows its progress, and prints identify's object
with the new profile's id. One implementation of the sequence: the server's.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

from app.cli import common
from app.cli.common import UsageError
from app.errors import one_line

HOLDER = "softarm calibrate"
POLL_S = 0.25


def register(commands: common.Commands) -> None:
    c = commands.add("calibrate", "run the identification sequence live, fit the model, save a profile",
                     parents=[common.JSON])  # fmt: skip
    c.add_argument("--rig", default="rig", help="the rig's name in the profile (letters, digits, . _ -)")
    c.add_argument("--apply", action="store_true", help="put the new profile in force (through the stability gate)")
    c.add_argument("--quick", action="store_true", help="a short sequence (about 20 s of rig time, not 85 s)")
    c.add_argument("--url", default=None, metavar="URL",
                   help="the server (default: http://SOFTARM_HOST:SOFTARM_PORT of the settings)")  # fmt: skip
    c.set_defaults(func=cmd_calibrate)


def _base(args: argparse.Namespace, host: str, port: int) -> str:
    if args.url is not None:
        if not args.url.startswith(("http://", "https://")):
            raise UsageError(f"--url: an http:// or https:// address (got {args.url!r})")
        return args.url.rstrip("/")
    return f"http://{'127.0.0.1' if host in ('0.0.0.0', '::') else host}:{port}"


def _detail(r: Any) -> str:
    try:
        detail = r.json().get("detail", r.text)
    except ValueError:
        detail = r.text
    if isinstance(detail, dict):
        detail = detail.get("message", str(detail))
    return str(detail).splitlines()[0] if detail else f"HTTP {r.status_code}"


def cmd_calibrate(args: argparse.Namespace) -> int:
    import re

    import httpx

    from app.ident.profiles import RIG_PATTERN
    from app.settings import load_settings

    if not re.match(RIG_PATTERN, args.rig):
        raise UsageError(
            f"--rig: letters, digits, '.', '_' and '-', at most 64, not starting with . _ - (got {args.rig!r})"
        )
    settings = load_settings()
    if "token" not in settings.model_fields_set:
        raise UsageError("SOFTARM_TOKEN: softarm calibrate needs the server's token (the one in its panel URL); "
                         "set SOFTARM_TOKEN in the environment or .env")  # fmt: skip
    base = _base(args, settings.host, settings.port)
    auth = {"Authorization": f"Bearer {settings.token}"}
    with httpx.Client(base_url=base, headers=auth, timeout=10.0) as http:
        try:
            health = http.get("/api/health")
        except httpx.HTTPError as exc:
            where = "--url" if args.url is not None else "SOFTARM_HOST, SOFTARM_PORT"
            raise UsageError(f"{where}: no softarm server answers at {base} ({one_line(exc)}); start `softarm run` "
                             "or `softarm serve --headless`") from None  # fmt: skip
        if health.status_code == 401:
            raise UsageError(f"SOFTARM_TOKEN: the server at {base} refuses this token")
        r = http.post("/api/lease", json={"holder": HOLDER})
        if r.status_code != 200:
            raise UsageError(f"lease: {_detail(r)} (the panel's operator holds it: release it, or wait)")
        lease = {"X-Lease": r.json()["lease_id"]}
        try:
            return _follow(http, lease, args, settings.lease_s)
        finally:
            http.delete("/api/lease", headers=lease)


def _follow(http: Any, lease: dict[str, str], args: argparse.Namespace, lease_s: float) -> int:
    r = http.post("/api/calibration/sequence", headers=lease,
                  json={"rig": args.rig, "apply": args.apply, "quick": args.quick})  # fmt: skip
    if r.status_code != 202:
        raise UsageError(f"calibration: {_detail(r)}")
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
