"""One SQLite database file shared by threads and processes: the catalog's and the queue's plumbing.

Each thread (and each forked process) gets its own connection, opened lazily and kept (closing
the last connection to a WAL database checkpoints it, ~1 ms) and held under its own lock while
used, so close() on any thread waits for a statement instead of freeing it; WAL mode, a long busy
timeout and ``BEGIN IMMEDIATE`` write transactions let several processes write at once.
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
import threading
import time
import weakref
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Self

BUSY_TIMEOUT_S = 30.0

_INHERITED: list[_Slot] = []
"""Connections a forked process found open: its parent's, kept (never closed or freed here, as
SQLite asks: closing one in the child could checkpoint or unlock what the parent still uses)."""


class _Slot:
    """One thread's connection and the lock it holds while using it (so another thread's close()
    waits for its statement or transaction to end: closing under a query frees memory the query
    uses, a segfault seen when two lifespans of one app shared a store)."""

    __slots__ = ("__weakref__", "conn", "lock", "owner", "pid")

    def __init__(self, owner: int) -> None:
        self.conn: sqlite3.Connection | None = None
        self.lock = threading.RLock()
        self.owner = owner  # id() of its store (which outlives it: the store's thread-local holds it)
        self.pid = os.getpid()


_SLOTS: weakref.WeakSet[_Slot] = weakref.WeakSet()  # every live thread's slot of every store (a dead one's goes)
_SLOTS_LOCK = threading.Lock()
_AT_FORK: list[_Slot] = []


def _before_fork() -> None:
    # A fork frees the other threads' states in the child, and with them the slots only their
    # thread-locals held (SQLite would close the parent's connections there): hold them all first.
    _SLOTS_LOCK.acquire()
    _AT_FORK[:] = list(_SLOTS)


def _after_fork_in_parent() -> None:
    _AT_FORK.clear()
    _SLOTS_LOCK.release()


def _after_fork_in_child() -> None:
    _INHERITED.extend(_AT_FORK)
    _AT_FORK.clear()
    _SLOTS_LOCK.release()


os.register_at_fork(before=_before_fork, after_in_parent=_after_fork_in_parent, after_in_child=_after_fork_in_child)


class SqliteStore:
    """The connections to `db_path` (created on first use, in WAL mode); subclasses add the tables."""

    def __init__(self, db_path: Path) -> None:
        self.db_path: Path = db_path
        self._local = threading.local()
        db_path.parent.mkdir(parents=True, exist_ok=True)
        self._enable_wal()

    # -- connections ------------------------------------------------------------------------

    def _connect(self) -> sqlite3.Connection:
        # check_same_thread=False only so that close() may close an idle thread's connection (under
        # its lock); each connection is otherwise used by the thread that opened it.
        conn = sqlite3.connect(self.db_path, timeout=BUSY_TIMEOUT_S, isolation_level=None, check_same_thread=False)
        conn.row_factory = sqlite3.Row
        conn.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
        # WAL + NORMAL: a commit survives a process crash; a power cut may lose the last few
        # commits but never corrupts the database. The run files are the record, not this index.
        conn.execute("PRAGMA synchronous = NORMAL")
        return conn

    @contextlib.contextmanager
    def _use(self) -> Iterator[sqlite3.Connection]:
        """This thread's connection, held for the block (opened on first use, and again after a
        fork or a close(): a connection is never shared across processes)."""
        slot: _Slot | None = getattr(self._local, "slot", None)
        if slot is None or slot.pid != os.getpid():
            if slot is not None:
                _INHERITED.append(slot)
            slot = self._local.slot = _Slot(id(self))
            with _SLOTS_LOCK:
                _SLOTS.add(slot)
        with slot.lock:
            if slot.conn is None:
                slot.conn = self._connect()
            yield slot.conn

    def _rows(self, sql: str, args: Sequence[Any] = ()) -> list[sqlite3.Row]:
        """The rows of one query."""
        with self._use() as conn:
            return conn.execute(sql, args).fetchall()

    def _row(self, sql: str, args: Sequence[Any] = ()) -> sqlite3.Row | None:
        """The first row of one query, None if it has none."""
        with self._use() as conn:
            row: sqlite3.Row | None = conn.execute(sql, args).fetchone()
            return row

    def close(self) -> None:
        """Close this process's connections, each once its thread is done with it (the next use
        on a thread opens a new one)."""
        pid, me = os.getpid(), id(self)
        with _SLOTS_LOCK:
            slots = [s for s in _SLOTS if s.owner == me and s.pid == pid]
        for slot in slots:
            with slot.lock:
                if slot.conn is not None:
                    slot.conn.close()
                    slot.conn = None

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
        with self._use() as conn:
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
                with self._use() as conn:
                    conn.execute("PRAGMA journal_mode = WAL")
                break
            except sqlite3.OperationalError as exc:
                if "locked" not in str(exc) or time.monotonic() > deadline:
                    raise
                time.sleep(0.01)
