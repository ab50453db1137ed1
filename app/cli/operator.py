"""`softarm status`, `softarm estop`, `softarm reset`: the operator's three buttons, without a browser.

They talk to the running server as the panel does: the e-stop needs the token only (whoever
can see may stop), the reset takes the lease for its one request (`--force` takes it from its
holder, audited), and each is in the audit log under `softarm estop (user@host)` and the like.
"""

from __future__ import annotations

import argparse
from typing import Any

from app.cli import common, server
from app.cli.common import UsageError


def register(commands: common.Commands) -> None:
    talk = [common.JSON, server.URL]
    st = commands.add("status", "the rig at a glance: control process, controller, joint, trip, lease, queue",
                      parents=talk)  # fmt: skip
    st.set_defaults(func=cmd_status)
    es = commands.add("estop", "emergency stop: the joint ramps to the safe state, latched until reset",
                      parents=talk)  # fmt: skip
    es.set_defaults(func=cmd_estop)
    rs = commands.add("reset", "clear a latched trip (the controller stays off until switched on)",
                      parents=[*talk, server.FORCE])  # fmt: skip
    rs.set_defaults(func=cmd_reset)


def _get(http: Any, path: str) -> Any:
    """A read's answer, or None when the server cannot give it (the control process is down: 503)."""
    r = http.get(path)
    return r.json() if r.status_code == 200 else None


def trip_line(trip: dict[str, Any] | None) -> str:
    if not trip:
        return "none"
    detail = f": {trip['detail']}" if trip.get("detail") else ""
    return f"{trip['cause']} at t = {trip['t_s']:.3f} s{detail}"


def cmd_status(args: argparse.Namespace) -> int:
    with server.connect(args.url, "status") as http:
        out = {
            "health": _get(http, "/api/health"),
            "state": _get(http, "/api/state"),
            "lease": _get(http, "/api/lease"),
            "queue": _get(http, "/api/queue"),
        }
    if args.json:
        common.emit_json(out)
        return 0
    health, state, lease, queue = out["health"] or {}, out["state"], out["lease"] or {}, out["queue"]
    alive = health.get("control_alive")
    common.echo(f"server   {health.get('status', '?')} (softarm {health.get('version', '?')})")
    driver = health.get("driver") or "?"
    common.echo(f"control  {'up' if alive else 'down'}" + (f", pid {health.get('control_pid')}, driver {driver}"
                                                            if alive else ""))  # fmt: skip
    if state is not None:
        common.echo(f"joint    {state['angle_rad']:+.4f} rad (reference {state['reference_rad']:+.4f} rad), "
                    f"Δp command {state['dp_cmd_kgcm2']:+.3f} kg/cm², t = {state['t_s']:.3f} s")  # fmt: skip
        common.echo(f"mode     {state['mode']}" + (", a plan runs" if state["plan_active"] else ""))
        common.echo(f"trip     {trip_line(state['trip'])}")
    holder = f"held by {lease['holder']!r} for {lease['expires_s']:.0f} s more" if lease.get("held") else "free"
    common.echo(f"lease    {holder}")
    if queue is not None:
        q = "stopped: " + queue["stopped"] if queue["stopped"] else "paused" if queue["paused"] else queue["status"]
        common.echo(f"queue    {q}; {len(queue['queued'])} queued" + (", one running" if queue["active"] else ""))
    return 0


def cmd_estop(args: argparse.Namespace) -> int:
    who = server.operator("estop")
    with server.connect(args.url, "estop") as http:
        r = http.post("/api/estop", headers={"X-Operator": who})
        if r.status_code != 200:
            raise UsageError(f"estop: {server.detail(r)}")
        state = _get(http, "/api/state")
    trip = state["trip"] if state is not None else None
    if args.json:
        common.emit_json({"detail": r.json()["detail"], "trip": trip})
    else:
        common.echo(f"{r.json()['detail']}; trip: {trip_line(trip)}")
    return 0


def cmd_reset(args: argparse.Namespace) -> int:
    who = server.operator("reset")
    with server.connect(args.url, "reset") as http:
        before = _get(http, "/api/state")
        with server.leased(http, who, force=args.force) as lease:
            r = http.post("/api/reset", headers=lease)
        if r.status_code != 200:
            raise UsageError(f"reset: {server.detail(r)}")
    cleared = before["trip"] if before is not None else None
    if args.json:
        common.emit_json({"detail": r.json()["detail"], "cleared": cleared})
    else:
        common.echo(f"{r.json()['detail']}" + (f" (cleared {trip_line(cleared)})" if cleared else " (no trip latched)"))
    return 0
