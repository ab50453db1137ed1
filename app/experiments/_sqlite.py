"""One SQLite database file shared by threads and processes: the catalog's and the queue's plumbing.

Each thread (and each forked process) gets its own connection, opened lazily and kept (closing
the last connection to a WAL database checkpoints it, ~1 ms); WAL mode, a long busy timeout and
``BEGIN IMMEDIATE`` write transactions let several processes write at once.
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Self

BUSY_TIMEOUT_S = 30.0


class SqliteStore:
    """The connections to `db_path` (created on first use, in WAL mode); subclasses add the tables."""

    def __init__(self, db_path: Path) -> None:
        self.db_path: Path = db_path
        self._local = threading.local()
        self._lock = threading.Lock()
        self._conns: list[tuple[int, sqlite3.Connection]] = []
        db_path.parent.mkdir(parents=True, exist_ok=True)
        self._enable_wal()

    # -- connections ------------------------------------------------------------------------

    def _connect(self) -> sqlite3.Connection:
        # check_same_thread=False only so that close() may close every thread's connection;
        # each connection is otherwise used by the thread that opened it.
        conn = sqlite3.connect(self.db_path, timeout=BUSY_TIMEOUT_S, isolation_level=None, check_same_thread=False)
        conn.row_factory = sqlite3.Row
        conn.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
        # WAL + NORMAL: a commit survives a process crash; a power cut may lose the last few
        # commits but never corrupts the database. The run files are the record, not this index.
        conn.execute("PRAGMA synchronous = NORMAL")
        return conn

    def _conn(self) -> sqlite3.Connection:
        """This thread's connection; a new one after a fork (never share one across processes)."""
        pid = os.getpid()
        conn: sqlite3.Connection | None = getattr(self._local, "conn", None)
        if conn is None or getattr(self._local, "pid", None) != pid:
            conn = self._connect()
            self._local.conn, self._local.pid = conn, pid
            with self._lock:
                self._conns.append((pid, conn))
        return conn

    def close(self) -> None:
        """Close this process's connections (the catalog reopens them on the next call)."""
        pid = os.getpid()
        with self._lock:
            mine = [c for p, c in self._conns if p == pid]
            self._conns = []
            self._local = threading.local()
        for conn in mine:
            conn.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # interpreter shutdown: nothing useful left to do
            self.close()

    @contextlib.contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        """A write transaction that takes the write lock up front (no deadlock on upgrade)."""
        conn = self._conn()
        conn.execute("BEGIN IMMEDIATE")
        try:
            yield conn
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")

    def _enable_wal(self) -> None:
        # WAL lets readers run while a writer commits; the mode is stored in the database file.
        # Switching to it needs an exclusive lock and SQLite may refuse at once (no busy wait)
        # while another process is creating the same database, so retry until the timeout.
        deadline = time.monotonic() + BUSY_TIMEOUT_S
        while True:
            try:
                self._conn().execute("PRAGMA journal_mode = WAL")
                break
            except sqlite3.OperationalError as exc:
                if "locked" not in str(exc) or time.monotonic() > deadline:
                    raise
                time.sleep(0.01)
