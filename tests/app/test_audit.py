"""The audit log: entries name the segment they were sent to; an old log is migrated on open."""

from __future__ import annotations

import sqlite3
from pathlib import Path

from app.experiments.audit import AUDIT_FILENAME, AuditLog, commands_between, utc_now

OLD_SCHEMA = """
CREATE TABLE audit (
    id INTEGER PRIMARY KEY AUTOINCREMENT, utc TEXT NOT NULL, who TEXT NOT NULL, action TEXT NOT NULL,
    request_json TEXT NOT NULL, outcome TEXT NOT NULL, detail TEXT NOT NULL
);
CREATE INDEX audit_utc ON audit (utc);
"""


def test_a_runs_commands_are_those_sent_to_its_segment(tmp_path: Path) -> None:
    since = utc_now()
    AuditLog(tmp_path, segment="a").record("op", "setpoint", {"angle_rad": 0.1}, "applied")
    AuditLog(tmp_path, segment="b").record("op", "estop", {}, "applied")
    until = utc_now()
    assert [c["action"] for c in commands_between(tmp_path, since, until, segment="a")] == ["setpoint"]
    assert [c["segment"] for c in commands_between(tmp_path, since, until, segment="b")] == ["b"]
    assert len(commands_between(tmp_path, since, until)) == 2  # no segment given: all of them


def test_a_log_from_before_the_segment_column_is_migrated(tmp_path: Path) -> None:
    conn = sqlite3.connect(tmp_path / AUDIT_FILENAME)
    try:
        conn.executescript(OLD_SCHEMA)
        conn.execute(
            "INSERT INTO audit (utc, who, action, request_json, outcome, detail) VALUES (?, 'op', 'reset', '{}',"
            " 'applied', '')",
            (utc_now(),),
        )
        conn.commit()
    finally:
        conn.close()
    since = "2000"
    log = AuditLog(tmp_path, segment="a")
    log.record("op", "setpoint", {}, "applied")
    AuditLog(tmp_path, segment="a")  # opening it again changes nothing
    entries = log.list()
    assert [(e["action"], e["segment"]) for e in entries] == [("setpoint", "a"), ("reset", "")]
    assert [c["action"] for c in commands_between(tmp_path, since, "9999", segment="a")] == ["setpoint"]
