"""The audit log: every command with who, when, what and the outcome, in SQLite.

Kept beside the runs catalog (`<data_dir>/audit.sqlite`) so a run's file can list the
commands that happened during it (the recorder reads them at the run's end). Each entry names
the segment (control process) it was sent to: softarms sharing a data dir keep their commands
apart. A log written before that column existed is migrated when opened (its entries' segment
is "", unknown, and no run claims them).
"""

from __future__ import annotations

import json
import sqlite3
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from app.database import SqliteStore

AUDIT_FILENAME = "audit.sqlite"
_SCHEMA = """
CREATE TABLE IF NOT EXISTS audit (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    utc TEXT NOT NULL,
    who TEXT NOT NULL,
    action TEXT NOT NULL,
    request_json TEXT NOT NULL,
    outcome TEXT NOT NULL,
    detail TEXT NOT NULL,
    segment TEXT NOT NULL DEFAULT ''
);
CREATE INDEX IF NOT EXISTS audit_utc ON audit (utc);
"""


def utc_now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


class AuditLog(SqliteStore):
    """Append-only; safe from several threads and processes (one connection per thread; `close`
    closes them all: a server closes its log when it stops).

    `segment`: the control process this log's writer sends commands to (recorded with each entry).
    """

    def __init__(self, data_dir: Path, segment: str = "") -> None:
        self.path = data_dir / AUDIT_FILENAME
        self.segment = segment
        super().__init__(self.path)
        with self._write() as conn:
            for statement in _SCHEMA.split(";"):
                if statement.strip():
                    conn.execute(statement)
            _migrate(conn)

    def record(self, who: str, action: str, request: Any, outcome: str, detail: str = "") -> dict[str, Any]:
        """Append one entry; returns it."""
        entry = {
            "utc": utc_now(),
            "who": who,
            "action": action,
            "request": request,
            "outcome": outcome,
            "detail": detail,
            "segment": self.segment,
        }
        with self._write() as conn:
            cur = conn.execute(
                "INSERT INTO audit (utc, who, action, request_json, outcome, detail, segment)"
                " VALUES (?, ?, ?, ?, ?, ?, ?)",
                (entry["utc"], who, action, json.dumps(request, default=str), outcome, detail, self.segment),
            )
            entry["id"] = cur.lastrowid
        return entry

    def list(
        self,
        limit: int = 100,
        since_utc: str | None = None,
        until_utc: str | None = None,
        segment: str | None = None,
        action: str | None = None,
    ) -> list[dict[str, Any]]:
        """Entries newest first (or, with a time window, oldest first within it); of one segment and
        one action if given."""
        where: list[str] = []
        args: list[Any] = []
        if segment is not None:
            where.append("segment = ?")
            args.append(segment)
        if action is not None:
            where.append("action = ?")
            args.append(action)
        window = bool(since_utc or until_utc)
        if window:
            where.append("utc >= ? AND utc <= ?")
            args += [since_utc or "", until_utc or "9999"]
        sql = "SELECT * FROM audit" + (f" WHERE {' AND '.join(where)}" if where else "")
        sql += " ORDER BY id ASC" if window else " ORDER BY id DESC"
        sql += " LIMIT ?"
        args.append(limit)
        rows = self._rows(sql, args)
        return [
            {
                "id": r["id"],
                "utc": r["utc"],
                "who": r["who"],
                "action": r["action"],
                "request": json.loads(r["request_json"]),
                "outcome": r["outcome"],
                "detail": r["detail"],
                "segment": r["segment"],
            }
            for r in rows
        ]


def _migrate(conn: sqlite3.Connection) -> None:
    """Add the segment column to a log from before it (idempotent; another process may race us)."""
    columns = {r[1] for r in conn.execute("PRAGMA table_info(audit)")}
    if "segment" in columns:
        return
    try:
        conn.execute("ALTER TABLE audit ADD COLUMN segment TEXT NOT NULL DEFAULT ''")
    except sqlite3.OperationalError as exc:
        if "duplicate column" not in str(exc):
            raise


def commands_between(
    data_dir: Path, since_utc: str, until_utc: str, segment: str | None = None
) -> list[dict[str, Any]]:
    """The audited commands of a time window sent to `segment` (for a run's file); empty without an audit log."""
    path = data_dir / AUDIT_FILENAME
    if not path.exists():
        return []
    with AuditLog(data_dir) as log:
        return log.list(limit=10_000, since_utc=since_utc, until_utc=until_utc, segment=segment)
