"""The experiment queue and its history, in SQLite beside the catalog (``<data_dir>/queue.sqlite``).

A campaign added is one row of ``campaigns`` and one ``entries`` row per run it asks for (items ×
repeats), in queue order (``position``). An entry goes queued → starting (its run id and the
control process's boot stamp written *before* the command is sent, so a restart can tell whether
that loop took it) → running (the runs-table row the loop gave it) → completed | aborted |
failed; an operator may remove a queued one. At most one entry is active (a unique index). The
queue's own state (paused, or stopped with a latched reason) is a row of ``state``. Every change
is one transaction, so a process killed at any point leaves the queue where it was.
"""

from __future__ import annotations

import json
import uuid
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

from app.campaigns.model import Campaign, CampaignItem
from app.database import SqliteStore

QUEUE_FILENAME = "queue.sqlite"
SCHEMA_VERSION = 1

EntryStatus = Literal["queued", "starting", "running", "completed", "aborted", "failed", "removed"]
ACTIVE: tuple[EntryStatus, ...] = ("starting", "running")
FINISHED: tuple[EntryStatus, ...] = ("completed", "aborted", "failed", "removed")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS campaigns (
    campaign_id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    added_utc TEXT NOT NULL,
    added_by TEXT NOT NULL,
    doc_json TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS entries (
    entry_id INTEGER PRIMARY KEY AUTOINCREMENT,
    campaign_id TEXT NOT NULL REFERENCES campaigns (campaign_id),
    item_index INTEGER NOT NULL,
    repeat_index INTEGER NOT NULL,
    position REAL NOT NULL,
    status TEXT NOT NULL,
    run_id TEXT,
    detail TEXT,
    queued_utc TEXT NOT NULL,
    started_utc TEXT,
    finished_utc TEXT,
    control_boot_ns INTEGER,
    plan_run INTEGER
);
CREATE INDEX IF NOT EXISTS entries_status ON entries (status, position);
CREATE UNIQUE INDEX IF NOT EXISTS entries_one_active ON entries ((status IN ('starting', 'running')))
    WHERE status IN ('starting', 'running');
CREATE INDEX IF NOT EXISTS entries_campaign ON entries (campaign_id, entry_id);
CREATE TABLE IF NOT EXISTS state (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""


def _now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def new_campaign_id() -> str:
    """``C<UTC time>-<8 hex>``: sortable by when it was added, unique across rigs."""
    return f"C{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}-{uuid.uuid4().hex[:8]}"


@dataclass(frozen=True)
class Entry:
    """One run a campaign asked for, where it is in the queue and how it went."""

    entry_id: int
    campaign_id: str
    campaign_name: str
    item_index: int
    repeat_index: int
    repeats: int
    position: float
    status: EntryStatus
    run_id: str | None
    detail: str | None
    queued_utc: str
    started_utc: str | None
    finished_utc: str | None
    item: CampaignItem
    requeue_interrupted: bool
    control_boot_ns: int | None = None  # the control process it was sent to (its segment's boot stamp)
    plan_run: int | None = None  # its row in that process's runs table

    def public(self) -> dict[str, Any]:
        """As the API and the CLI show it."""
        return {
            "entry_id": self.entry_id,
            "campaign_id": self.campaign_id,
            "campaign": self.campaign_name,
            "item": self.item_index,
            "repeat": self.repeat_index,
            "repeats": self.repeats,
            "status": self.status,
            "run_id": self.run_id,
            "detail": self.detail,
            "plan": self.item.plan.kind,
            "controller": self.item.controller,
            "duration_s": float(self.item.plan.duration_s),
            "settle_s": float(self.item.settle_s),
            "queued_utc": self.queued_utc,
            "started_utc": self.started_utc,
            "finished_utc": self.finished_utc,
        }


@dataclass(frozen=True)
class QueueState:
    """Whether the queue may start its next entry: not while paused, nor while stopped (latched)."""

    paused: bool
    stopped: str | None  # why it stopped (an item tripped, a refusal); only resume clears it
    allowed_by: str | None = None  # the lease holder who added or resumed it: the queue may run under their lease
    abort_entry: int | None = None  # an operator asked to abort this entry's run (kept across a restart)

    @property
    def runs(self) -> bool:
        return not self.paused and self.stopped is None


class QueueStore(SqliteStore):
    """The queue of one data directory; safe from several threads and processes."""

    def __init__(self, data_root: Path) -> None:
        super().__init__(Path(data_root).expanduser().resolve() / QUEUE_FILENAME)
        self._campaigns: dict[str, tuple[str, Campaign]] = {}
        with self._write() as conn:
            version = int(conn.execute("PRAGMA user_version").fetchone()[0])
            if version > SCHEMA_VERSION:
                raise RuntimeError(f"{self.db_path} has schema version {version}, this code knows {SCHEMA_VERSION}")
            for statement in _SCHEMA.split(";"):
                if statement.strip():
                    conn.execute(statement)
            conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

    # -- campaigns -------------------------------------------------------------------------

    def add(self, campaign: Campaign, added_by: str) -> tuple[str, list[Entry]]:
        """Queue every run of `campaign` after what is queued; (its id, its entries)."""
        campaign_id = new_campaign_id()
        now = _now()
        with self._write() as conn:
            conn.execute(
                "INSERT INTO campaigns VALUES (?, ?, ?, ?, ?)",
                (campaign_id, campaign.name, now, added_by, campaign.model_dump_json()),
            )
            last = conn.execute("SELECT MAX(position) FROM entries").fetchone()[0]
            position = float(last or 0.0)
            for i, item in enumerate(campaign.items):
                for r in range(item.repeat):
                    position += 1.0
                    conn.execute(
                        "INSERT INTO entries (campaign_id, item_index, repeat_index, position, status, queued_utc)"
                        " VALUES (?, ?, ?, ?, 'queued', ?)",
                        (campaign_id, i, r, position, now),
                    )
        return campaign_id, self.entries(campaign_id=campaign_id)

    def campaign(self, campaign_id: str) -> tuple[str, Campaign] | None:
        """(name, campaign) as it was added; None if there is no such campaign."""
        if campaign_id not in self._campaigns:
            row = self._row("SELECT name, doc_json FROM campaigns WHERE campaign_id = ?", (campaign_id,))
            if row is None:
                return None
            self._campaigns[campaign_id] = (str(row["name"]), Campaign.model_validate_json(row["doc_json"]))
        return self._campaigns[campaign_id]

    def campaigns(self) -> list[dict[str, Any]]:
        """Every campaign added, newest first, with its entries counted by status."""
        rows = self._rows(
            "SELECT c.campaign_id, c.name, c.added_utc, c.added_by, e.status, COUNT(e.entry_id) AS n"
            " FROM campaigns c LEFT JOIN entries e ON e.campaign_id = c.campaign_id"
            " GROUP BY c.campaign_id, e.status ORDER BY c.added_utc DESC"
        )
        out: dict[str, dict[str, Any]] = {}
        for r in rows:
            c = out.setdefault(r["campaign_id"], {"campaign_id": r["campaign_id"], "name": r["name"],
                                                  "added_utc": r["added_utc"], "added_by": r["added_by"],
                                                  "entries": {}})  # fmt: skip
            if r["status"] is not None:
                c["entries"][r["status"]] = int(r["n"])
        return list(out.values())

    # -- entries ---------------------------------------------------------------------------

    def _entry(self, row: Any) -> Entry:
        found = self.campaign(row["campaign_id"])
        assert found is not None, row["campaign_id"]  # entries reference their campaign
        name, campaign = found
        item = campaign.items[int(row["item_index"])]
        return Entry(
            entry_id=int(row["entry_id"]),
            campaign_id=str(row["campaign_id"]),
            campaign_name=name,
            item_index=int(row["item_index"]),
            repeat_index=int(row["repeat_index"]),
            repeats=item.repeat,
            position=float(row["position"]),
            status=row["status"],
            run_id=row["run_id"],
            detail=row["detail"],
            queued_utc=row["queued_utc"],
            started_utc=row["started_utc"],
            finished_utc=row["finished_utc"],
            item=item,
            requeue_interrupted=campaign.requeue_interrupted,
            control_boot_ns=row["control_boot_ns"],
            plan_run=row["plan_run"],
        )

    def entries(self, statuses: tuple[str, ...] | None = None, campaign_id: str | None = None,
                newest_first: bool = False, limit: int = 100_000) -> list[Entry]:  # fmt: skip
        """Entries in queue order (or finished ones newest first), filtered by status and campaign."""
        where: list[str] = []
        args: list[Any] = []
        if statuses:
            where.append(f"status IN ({', '.join('?' * len(statuses))})")
            args.extend(statuses)
        if campaign_id is not None:
            where.append("campaign_id = ?")
            args.append(campaign_id)
        order = "COALESCE(finished_utc, queued_utc) DESC, entry_id DESC" if newest_first else "position, entry_id"
        sql = f"SELECT * FROM entries {'WHERE ' + ' AND '.join(where) if where else ''} ORDER BY {order} LIMIT ?"
        return [self._entry(r) for r in self._rows(sql, (*args, limit))]

    def get(self, entry_id: int) -> Entry | None:
        """Entry `entry_id`, whatever its status; None if there is none."""
        row = self._row("SELECT * FROM entries WHERE entry_id = ?", (entry_id,))
        return None if row is None else self._entry(row)

    def active(self) -> Entry | None:
        """The entry starting or running (at most one)."""
        found = self.entries(ACTIVE)
        return found[0] if found else None

    def next_queued(self) -> Entry | None:
        """The entry the queue runs next (the first queued by position)."""
        found = self.entries(("queued",), limit=1)
        return found[0] if found else None

    def _set(self, entry_id: int, expect: tuple[str, ...], **columns: Any) -> bool:
        """Change an entry's columns if its status is one of `expect`; False if it was not."""
        sets = ", ".join(f"{k} = ?" for k in columns)
        with self._write() as conn:
            cur = conn.execute(
                f"UPDATE entries SET {sets} WHERE entry_id = ? AND status IN ({', '.join('?' * len(expect))})",
                (*columns.values(), entry_id, *expect),
            )
            return cur.rowcount == 1

    def mark_starting(self, entry_id: int, run_id: str, control_boot_ns: int) -> bool:
        """The run id chosen and the control process named, before the command is sent (a restart
        then looks for this run in that process); False if the entry is no longer queued."""
        return self._set(entry_id, ("queued",), status="starting", run_id=run_id, started_utc=_now(),
                         control_boot_ns=control_boot_ns)  # fmt: skip

    def mark_running(self, entry_id: int, plan_run: int | None = None) -> bool:
        """The loop took it, as row `plan_run` of its runs table (None: not known yet)."""
        return self._set(entry_id, ("starting", "running"), status="running", plan_run=plan_run)

    def finish(self, entry_id: int, status: EntryStatus, detail: str | None = None, *, stop: str | None = None,
               requeue: bool = False) -> Entry | None:  # fmt: skip
        """An active entry's end in one transaction with what follows from it: the queue's latched
        stop (`stop`, its reason) and the entry queued again at the head (`requeue`). The new entry,
        if any; None also when the entry was not active."""
        with self._write() as conn:
            cur = conn.execute(
                f"UPDATE entries SET status = ?, detail = ?, finished_utc = ? WHERE entry_id = ?"
                f" AND status IN ({', '.join('?' * len(ACTIVE))})",
                (status, detail, _now(), entry_id, *ACTIVE),
            )
            if cur.rowcount != 1:
                return None
            if stop is not None:
                conn.execute("INSERT OR REPLACE INTO state VALUES ('stopped', ?)", (json.dumps(stop),))
            new_id = None
            if requeue:
                row = conn.execute("SELECT * FROM entries WHERE entry_id = ?", (entry_id,)).fetchone()
                first = conn.execute("SELECT MIN(position) FROM entries WHERE status = 'queued'").fetchone()[0]
                position = float(first) - 1.0 if first is not None else float(row["position"])
                new_id = conn.execute(
                    "INSERT INTO entries (campaign_id, item_index, repeat_index, position, status, queued_utc)"
                    " VALUES (?, ?, ?, ?, 'queued', ?)",
                    (row["campaign_id"], row["item_index"], row["repeat_index"], position, _now()),
                ).lastrowid
        return self.get(int(new_id)) if new_id else None

    def unstart(self, entry_id: int, stop: str | None = None) -> bool:
        """Back to queued: its command never reached the loop (or the loop refused it), with the
        queue's latched stop (`stop`) in the same transaction."""
        with self._write() as conn:
            cur = conn.execute("UPDATE entries SET status = 'queued', run_id = NULL, started_utc = NULL,"
                               " control_boot_ns = NULL, plan_run = NULL WHERE entry_id = ? AND status = 'starting'",
                               (entry_id,))  # fmt: skip
            if cur.rowcount == 1 and stop is not None:
                conn.execute("INSERT OR REPLACE INTO state VALUES ('stopped', ?)", (json.dumps(stop),))
            return cur.rowcount == 1

    def remove(self, entry_id: int) -> bool:
        """Take a queued entry out (kept in the history as removed); False if it is not queued."""
        return self._set(entry_id, ("queued",), status="removed", finished_utc=_now(), detail="removed")

    def clear(self) -> int:
        """Remove every queued entry; how many."""
        with self._write() as conn:
            cur = conn.execute("UPDATE entries SET status = 'removed', finished_utc = ?, detail = 'cleared'"
                               " WHERE status = 'queued'", (_now(),))  # fmt: skip
            return cur.rowcount

    def move(self, entry_id: int, index: int) -> bool:
        """Put a queued entry at `index` (0: next) among the queued; False if it is not queued."""
        with self._write() as conn:  # read and renumber in one transaction: the queue is whole-number spaced
            rows = conn.execute("SELECT entry_id FROM entries WHERE status = 'queued' ORDER BY position, entry_id"
                                ).fetchall()  # fmt: skip
            order = [int(r[0]) for r in rows]
            if entry_id not in order:
                return False
            order.remove(entry_id)
            order.insert(max(0, min(index, len(order))), entry_id)
            base = conn.execute("SELECT MIN(position) FROM entries WHERE status = 'queued'").fetchone()[0]
            for i, eid in enumerate(order):
                conn.execute("UPDATE entries SET position = ? WHERE entry_id = ?", (float(base) + i, eid))
            return True

    # -- the queue's state -----------------------------------------------------------------

    def state(self) -> QueueState:
        """Paused, stopped (why), under whose lease it may run, and an abort asked for (an entry id)."""
        rows: dict[str, str] = {r["key"]: r["value"] for r in self._rows("SELECT key, value FROM state")}
        return QueueState(
            paused=json.loads(rows.get("paused", "false")),
            stopped=json.loads(rows.get("stopped", "null")),
            allowed_by=json.loads(rows.get("allowed_by", "null")),
            abort_entry=json.loads(rows.get("abort_entry", "null")),
        )

    def set_state(self, *, paused: bool | None = None, stopped: str | Literal[False] | None = False,
                  allowed_by: str | Literal[False] | None = False,
                  abort_entry: int | Literal[False] | None = False) -> QueueState:  # fmt: skip
        """Pause/unpause, latch a stop (a reason) or clear it (None), say under whose lease it may run;
        False leaves `stopped` and `allowed_by` as they are."""
        with self._write() as conn:
            if paused is not None:
                conn.execute("INSERT OR REPLACE INTO state VALUES ('paused', ?)", (json.dumps(paused),))
            if stopped is not False:
                conn.execute("INSERT OR REPLACE INTO state VALUES ('stopped', ?)", (json.dumps(stopped),))
            if allowed_by is not False:
                conn.execute("INSERT OR REPLACE INTO state VALUES ('allowed_by', ?)", (json.dumps(allowed_by),))
            if abort_entry is not False:
                conn.execute("INSERT OR REPLACE INTO state VALUES ('abort_entry', ?)", (json.dumps(abort_entry),))
        return self.state()
