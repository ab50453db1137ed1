"""The experiment queue and its history, in SQLite beside the catalog (``<data_dir>/queue.sqlite``).

A campaign added is one row of ``campaigns`` and one ``entries`` row per run it asks for (items ×
repeats), in queue order (``position``). An entry goes queued → starting (its run id chosen and
written *before* the command is sent, so a restart can tell whether the loop took it) → running
→ completed | aborted | failed; an operator may remove a queued one. The queue's own state (paused,
or stopped with a latched reason) is a row of ``state``. Every change is one transaction, so a
process killed at any point leaves the queue where it was.
"""

from __future__ import annotations

import json
import uuid
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

from app.campaigns.model import Campaign, CampaignItem
from app.experiments._sqlite import SqliteStore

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
    finished_utc TEXT
);
CREATE INDEX IF NOT EXISTS entries_status ON entries (status, position);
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
            row = self._conn().execute("SELECT name, doc_json FROM campaigns WHERE campaign_id = ?",
                                       (campaign_id,)).fetchone()  # fmt: skip
            if row is None:
                return None
            self._campaigns[campaign_id] = (str(row["name"]), Campaign.model_validate_json(row["doc_json"]))
        return self._campaigns[campaign_id]

    def campaigns(self) -> list[dict[str, Any]]:
        """Every campaign added, newest first, with its entries counted by status."""
        rows = (
            self._conn()
            .execute(
                "SELECT c.campaign_id, c.name, c.added_utc, c.added_by, e.status, COUNT(e.entry_id) AS n"
                " FROM campaigns c LEFT JOIN entries e ON e.campaign_id = c.campaign_id"
                " GROUP BY c.campaign_id, e.status ORDER BY c.added_utc DESC"
            )
            .fetchall()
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
        return [self._entry(r) for r in self._conn().execute(sql, (*args, limit)).fetchall()]

    def get(self, entry_id: int) -> Entry | None:
        row = self._conn().execute("SELECT * FROM entries WHERE entry_id = ?", (entry_id,)).fetchone()
        return None if row is None else self._entry(row)

    def active(self) -> Entry | None:
        """The entry starting or running (at most one)."""
        found = self.entries(ACTIVE)
        return found[0] if found else None

    def next_queued(self) -> Entry | None:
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

    def mark_starting(self, entry_id: int, run_id: str) -> bool:
        """The run id chosen, before the command is sent (a restart then looks for this run)."""
        return self._set(entry_id, ("queued",), status="starting", run_id=run_id, started_utc=_now())

    def mark_running(self, entry_id: int) -> bool:
        return self._set(entry_id, ("starting",), status="running")

    def finish(self, entry_id: int, status: EntryStatus, detail: str | None = None) -> bool:
        """An active entry's end: completed, aborted (its run kept) or failed (never ran, or tripped)."""
        return self._set(entry_id, ACTIVE, status=status, detail=detail, finished_utc=_now())

    def unstart(self, entry_id: int) -> bool:
        """Back to queued: its command never reached the loop (a refusal before the loop took it)."""
        return self._set(entry_id, ("starting",), status="queued", run_id=None, started_utc=None)

    def requeue(self, entry: Entry) -> Entry:
        """Queue `entry`'s run again at the head of the queue (an interrupted item the campaign
        asks to run again); the interrupted entry stays in the history."""
        with self._write() as conn:
            first = conn.execute("SELECT MIN(position) FROM entries WHERE status = 'queued'").fetchone()[0]
            position = float(first) - 1.0 if first is not None else entry.position
            cur = conn.execute(
                "INSERT INTO entries (campaign_id, item_index, repeat_index, position, status, queued_utc)"
                " VALUES (?, ?, ?, ?, 'queued', ?)",
                (entry.campaign_id, entry.item_index, entry.repeat_index, position, _now()),
            )
            new_id = cur.lastrowid
        found = self.get(int(new_id or 0))
        assert found is not None
        return found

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
        entry = self.get(entry_id)
        if entry is None or entry.status != "queued":
            return False
        queued = [e for e in self.entries(("queued",)) if e.entry_id != entry_id]
        index = max(0, min(index, len(queued)))
        before = queued[index - 1].position if index > 0 else (queued[0].position - 2.0 if queued else 0.0)
        after = queued[index].position if index < len(queued) else before + 2.0
        return self._set(entry_id, ("queued",), position=(before + after) / 2.0)

    # -- the queue's state -----------------------------------------------------------------

    def state(self) -> QueueState:
        rows = dict(self._conn().execute("SELECT key, value FROM state").fetchall())
        return QueueState(
            paused=json.loads(rows.get("paused", "false")),
            stopped=json.loads(rows.get("stopped", "null")),
            allowed_by=json.loads(rows.get("allowed_by", "null")),
        )

    def set_state(self, *, paused: bool | None = None, stopped: str | Literal[False] | None = False,
                  allowed_by: str | Literal[False] | None = False) -> QueueState:  # fmt: skip
        """Pause/unpause, latch a stop (a reason) or clear it (None), say under whose lease it may run;
        False leaves `stopped` and `allowed_by` as they are."""
        with self._write() as conn:
            if paused is not None:
                conn.execute("INSERT OR REPLACE INTO state VALUES ('paused', ?)", (json.dumps(paused),))
            if stopped is not False:
                conn.execute("INSERT OR REPLACE INTO state VALUES ('stopped', ?)", (json.dumps(stopped),))
            if allowed_by is not False:
                conn.execute("INSERT OR REPLACE INTO state VALUES ('allowed_by', ?)", (json.dumps(allowed_by),))
        return self.state()
