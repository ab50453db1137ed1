"""`softarm queue`: campaigns added to the running server's experiment queue, and the queue driven.

`add FILE` reads the campaign file here first (one line naming the item and field, nothing
sent) and then queues it through POST /api/queue; `add FILE --check` runs the server's own checks
(POST /api/queue/check), or the same gate offline when no server answers. The other subcommands
are the queue's routes.
Writes act as `softarm queue (user@host)` (the audit log's who) without taking the lease: the
server lets anyone with the token act on the queue while no other operator holds the lease, and
never refuses a pause or an abort. `--force` takes the lease first (audited as a takeover).
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from typing import Any

from app.cli import common, server
from app.cli.common import UsageError


def register(commands: common.Commands) -> None:
    commands.add_group("queue", "the server's experiment queue: campaigns run in order, unattended")
    talk = [common.JSON, server.URL]
    acts = [*talk, server.FORCE]
    add = commands.add("queue add", "queue a campaign file (YAML or JSON: name, items)", parents=acts)
    add.add_argument("file", metavar="FILE", help="the campaign: {name, items: [{plan, controller, repeat, ...}]}")
    add.add_argument("--check", action="store_true",
                     help="only check it as the server would (offline with none); queue nothing")  # fmt: skip
    add.set_defaults(func=cmd_add)
    ls = commands.add("queue ls", "what runs, what waits and why, what is queued (with the ETA)",
                      parents=talk)  # fmt: skip
    ls.set_defaults(func=cmd_ls)
    for name, help_text in (("pause", "start no new entry (the running one finishes)"),
                            ("resume", "go on: clears a pause and a latched stop (a trip, an abort)"),
                            ("abort", "abort the running entry (its run is kept) and stop the queue"),
                            ("clear", "remove every queued entry (kept in the history)")):  # fmt: skip
        c = commands.add(f"queue {name}", help_text, parents=talk if name in ("pause", "abort") else acts)
        c.set_defaults(func=cmd_action, action=name)
    rm = commands.add("queue remove", "take a queued entry out", parents=acts)
    rm.add_argument("entry", type=ENTRY, metavar="ENTRY", help="its entry id (queue ls)")
    rm.set_defaults(func=cmd_remove)
    mv = commands.add("queue move", "put a queued entry at a place in the queue (0: next)", parents=acts)
    mv.add_argument("entry", type=ENTRY, metavar="ENTRY", help="its entry id (queue ls)")
    mv.add_argument("index", type=INDEX, metavar="INDEX", help="its place among the queued, from 0")
    mv.set_defaults(func=cmd_move)
    hist = commands.add("queue history", "finished entries, newest first", parents=talk)
    hist.add_argument("--campaign", default=None, metavar="ID", help="only this campaign's")
    common.add_number(hist, "--limit", LIMIT, default=50, help="at most this many")
    hist.set_defaults(func=cmd_history)
    show = commands.add("queue show", "a campaign's results: each item's runs and metrics (mean ± spread)",
                        parents=talk)  # fmt: skip
    show.add_argument("campaign", metavar="CAMPAIGN", help="its id (queue add prints it)")
    show.set_defaults(func=cmd_show)


ENTRY = common.Number(1, 2**62, integer=True)
INDEX = common.Number(0, 100_000, integer=True)
LIMIT = common.Number(1, 100_000, integer=True)


def _answer(r: Any, what: str) -> Any:
    if r.status_code >= 400:
        raise UsageError(f"{what}: {server.detail(r)}")
    return r.json()


@contextlib.contextmanager
def _acting(args: argparse.Namespace, command: str) -> Iterator[tuple[Any, dict[str, str]]]:
    """The server and the headers a write sends: who acts, and with --force the lease taken."""
    who = server.operator(command)
    with server.connect(args.url, command) as http:
        if getattr(args, "force", False):
            with server.leased(http, who, force=True) as lease:
                yield http, {"X-Operator": who, **lease}
        else:
            yield http, {"X-Operator": who}


def _line(e: dict[str, Any]) -> str:
    run = f" run {e['run_id']}" if e.get("run_id") else ""
    why = f" ({e['detail']})" if e.get("detail") else ""
    return (f"{e['entry_id']:>6}  {e['status']:<9} {e['campaign']} item {e['item']} "
            f"[{e['repeat'] + 1}/{e['repeats']}] {e['plan']} with {e['controller']}{run}{why}")  # fmt: skip


def _show_queue(q: dict[str, Any], as_json: bool) -> int:
    if as_json:
        common.emit_json(q)
        return 0
    state = "stopped: " + q["stopped"] if q["stopped"] else "paused" if q["paused"] else None
    status = q["status"]  # "idle", "paused", or what it waits for
    if state is not None and not status.startswith(state):
        status = f"{state}; {status}"
    common.echo(f"queue {status}; {len(q['queued'])} queued, ETA {q['eta_s']:.0f} s")
    if q["active"]:
        common.echo(_line(q["active"]))
    for e in q["queued"]:
        common.echo(_line(e))
    return 0


def cmd_add(args: argparse.Namespace) -> int:
    from app.campaigns.model import load_campaign

    try:
        campaign = load_campaign(args.file)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    runs = sum(i.repeat for i in campaign.items)
    body = campaign.model_dump(mode="json", exclude_unset=True)
    if args.check:
        try:  # the server's own checks: its rig's limits and controllers, the gate on its model in force
            with server.connect(args.url, "queue add --check") as http:
                _answer(http.post("/api/queue/check", json=body), "queue")
            on = "by the server"
        except server.NoServerError:  # none answers: the same gate, on the paper's model
            from app.campaigns.check import check_offline

            try:
                check_offline(campaign)
            except ValueError as exc:
                raise UsageError(str(exc)) from None
            on = "offline, on the paper's model (no server answers: its rig's limits wait until it is queued)"
        out = {"name": campaign.name, "items": len(campaign.items), "runs": runs, "checked": on}
        if args.json:
            common.emit_json(out)
        else:
            common.echo(f"{args.file}: campaign {campaign.name!r}, {len(campaign.items)} items, {runs} runs: "
                        f"valid, checked {on}")  # fmt: skip
        return 0
    with _acting(args, "queue add") as (http, headers):
        added = _answer(http.post("/api/queue", headers=headers, json=body), "queue")
    if args.json:
        common.emit_json(added)
    else:
        common.echo(f"campaign {added['campaign_id']} ({campaign.name}): {len(added['entries'])} runs queued")
    return 0


def cmd_ls(args: argparse.Namespace) -> int:
    with server.connect(args.url, "queue ls") as http:
        return _show_queue(_answer(http.get("/api/queue"), "queue"), args.json)


def cmd_action(args: argparse.Namespace) -> int:
    with _acting(args, f"queue {args.action}") as (http, headers):
        q = _answer(http.post(f"/api/queue/{args.action}", headers=headers), f"queue {args.action}")
    return _show_queue(q, args.json)


def cmd_remove(args: argparse.Namespace) -> int:
    with _acting(args, "queue remove") as (http, headers):
        q = _answer(http.delete(f"/api/queue/entries/{int(args.entry)}", headers=headers), "ENTRY")
    return _show_queue(q, args.json)


def cmd_move(args: argparse.Namespace) -> int:
    with _acting(args, "queue move") as (http, headers):
        q = _answer(
            http.put(f"/api/queue/entries/{int(args.entry)}", headers=headers, json={"index": int(args.index)}),
            "ENTRY",
        )
    return _show_queue(q, args.json)


def cmd_history(args: argparse.Namespace) -> int:
    params: dict[str, Any] = {"limit": int(args.limit)}
    if args.campaign:
        params["campaign"] = args.campaign
    with server.connect(args.url, "queue history") as http:
        done = _answer(http.get("/api/queue/history", params=params), "queue history")
    if args.json:
        common.emit_json(done)
    else:
        for e in done:
            common.echo(_line(e))
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    with server.connect(args.url, "queue show") as http:
        summary = _answer(http.get(f"/api/queue/campaigns/{args.campaign}"), "CAMPAIGN")
    if args.json:
        common.emit_json(summary)
        return 0
    counts = ", ".join(f"{n} {s}" for s, n in sorted(summary["entries"].items()))
    common.echo(f"campaign {summary['campaign_id']} ({summary['name']}), added {summary['added_utc']} by "
                f"{summary['added_by']}: {counts}")  # fmt: skip
    for item in summary["items"]:
        done = sum(1 for r in item["runs"] if r["status"] == "completed")
        common.echo(
            f"item {item['item']}: {item['plan']} with {item['controller']}, {done}/{item['repeats']} completed"
        )
        for name, m in item["metrics"].items():
            spread = f" ± {m['std']:.4g}" if m["std"] is not None else ""
            common.echo(f"    {name:<24} {m['mean']:.4g}{spread}  (n {m['n']}, {m['min']:.4g}–{m['max']:.4g})")
    return 0
