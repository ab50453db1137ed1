"""SQLite catalog of the runs in the data directory, for listing, filtering and sorting.

The run files (``<data_dir>/runs/<run_id>.h5``) are the record; the catalog (``catalog.sqlite``)
indexes them: one row per run with the identifying columns, one REAL column per headline metric
(so the report and the panel can sort by, e.g., overshoot) and the full metrics and metadata as
JSON. Each thread (and each forked process) gets its own connection, opened lazily and kept
(closing the last connection to a WAL database checkpoints it, ~1 ms); WAL mode, a long busy
timeout and ``BEGIN IMMEDIATE`` write transactions let several processes write at once.
Paths are stored relative to the data directory and never leave it.
"""

from __future__ import annotations

import builtins
import json
import logging
import math
import os
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.database import SqliteStore
from app.experiments.runfile import RunMeta, RunStatus

logger = logging.getLogger(__name__)

CATALOG_FILENAME = "catalog.sqlite"
SCHEMA_VERSION = 4
"""Stored in ``PRAGMA user_version``. 2 added ``sweep_id`` (the points of a sweep), 3 ``campaign_id``,
4 ``joint`` (the rig's joint a run's signals are: the plan's target; NULL for a run that named no rig)."""

HEADLINE_METRICS: tuple[str, ...] = (
    "rise_time_s",
    "overshoot_pct",
    "settling_time_s",
    "steady_state_error_rad",
    "iae",
    "ise",
    "itae",
    "max_abs_error_rad",
    "rms_error_rad",
    "phase_lag_deg",
    "saturation_fraction",
)
"""Metrics with their own REAL column (NULL when absent, e.g. the ``_rad`` ones of torque runs)."""

SORTABLE_COLUMNS: frozenset[str] = frozenset(
    ("started_utc", "run_id", "plan_kind", "controller", "status", "duration_s", *HEADLINE_METRICS)
)

_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS runs (
    run_id TEXT PRIMARY KEY,
    started_utc TEXT NOT NULL,
    plan_kind TEXT NOT NULL,
    controller TEXT NOT NULL,
    status TEXT NOT NULL,
    duration_s REAL,
    seed INTEGER,
    path TEXT NOT NULL,
    {", ".join(f"{m} REAL" for m in HEADLINE_METRICS)},
    metrics_json TEXT NOT NULL,
    meta_json TEXT NOT NULL,
    sweep_id TEXT,
    campaign_id TEXT,
    joint TEXT
);
CREATE INDEX IF NOT EXISTS runs_started ON runs (started_utc);
CREATE INDEX IF NOT EXISTS runs_plan_kind ON runs (plan_kind, started_utc);
CREATE INDEX IF NOT EXISTS runs_controller ON runs (controller, started_utc);
CREATE INDEX IF NOT EXISTS runs_status ON runs (status, started_utc);
CREATE INDEX IF NOT EXISTS runs_sweep ON runs (sweep_id);
CREATE INDEX IF NOT EXISTS runs_campaign ON runs (campaign_id, started_utc);
CREATE INDEX IF NOT EXISTS runs_joint ON runs (joint, started_utc);
"""
_MIGRATIONS = {  # from version N to N + 1
    1: "ALTER TABLE runs ADD COLUMN sweep_id TEXT",
    2: "ALTER TABLE runs ADD COLUMN campaign_id TEXT",
    3: "ALTER TABLE runs ADD COLUMN joint TEXT",
}

_COLUMNS = (
    "run_id",
    "started_utc",
    "plan_kind",
    "controller",
    "status",
    "duration_s",
    "seed",
    "path",
    *HEADLINE_METRICS,
    "metrics_json",
    "meta_json",
    "sweep_id",
    "campaign_id",
    "joint",
)


def data_dir() -> Path:
    """The data directory of the settings (``SOFTARM_DATA_DIR`` in the environment or ``.env``,
    else ``./data``), as an absolute path; read now, so a changed environment is seen."""
    from app.settings import load_settings  # pydantic-settings: only where the settings decide

    return load_settings().data_root


def runs_dir(data_dir: str | os.PathLike[str]) -> Path:
    """``<data_dir>/runs/`` as an absolute path (not created here; ``Catalog`` creates it)."""
    return Path(data_dir).expanduser().resolve() / "runs"


def run_path(data_dir: str | os.PathLike[str], run_id: str) -> Path:
    """Where the file of run ``run_id`` lives: ``<data_dir>/runs/<run_id>.h5``."""
    return runs_dir(data_dir) / f"{run_id}.h5"


@dataclass(frozen=True)
class CatalogEntry:
    """One catalogued run.

    Attributes:
        path: The run file, absolute (resolved inside the data dir; may not exist yet while the
            run is still being recorded).
        relpath: ``path`` relative to the data dir, as stored.
        metrics: The run's metrics dict (all of them, not only the headline columns).
        meta: The full metadata as added/updated in the catalog.
    """

    run_id: str
    started_utc: str
    plan_kind: str
    controller: str
    status: str
    duration_s: float | None
    seed: int | None
    path: Path
    relpath: str
    metrics: dict[str, Any]
    meta: RunMeta


def _metric_value(v: Any) -> float | None:
    """A sortable REAL for a metric, or NULL for None/NaN/non-numbers."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def _row_values(meta: RunMeta, relpath: str) -> tuple[Any, ...]:
    meta_json = meta.to_json()
    # Round-trip through pydantic's JSON so metrics_json holds exactly what meta_json holds.
    metrics = json.loads(meta_json)["metrics"]
    return (
        meta.run_id,
        meta.started_utc,
        meta.plan_kind,
        meta.controller,
        meta.status,
        meta.duration_s,
        meta.seed,
        relpath,
        *(_metric_value(metrics.get(m)) for m in HEADLINE_METRICS),
        json.dumps(metrics),
        meta_json,
        meta.sweep_id,
        meta.campaign_id,
        meta.joint,
    )


class Catalog(SqliteStore):
    """The runs of one data directory; safe to use from several threads and processes at once.

    Usable as a context manager (``with Catalog(d) as cat:``) to close its connections.
    """

    def __init__(self, data_dir: str | os.PathLike[str] | None = None) -> None:
        """Open (and on first use create) ``<data_dir>/catalog.sqlite`` and ``<data_dir>/runs/``.

        Args:
            data_dir: The data directory; the settings' (``SOFTARM_DATA_DIR``, ``.env``) if None.
        """
        from app.settings import load_settings

        root = Path(data_dir).expanduser().resolve() if data_dir is not None else load_settings().data_root
        self.root: Path = root
        runs_dir(root).mkdir(parents=True, exist_ok=True)
        super().__init__(root / CATALOG_FILENAME)
        self._init_schema()

    def _init_schema(self) -> None:
        with self._write() as conn:
            version = int(conn.execute("PRAGMA user_version").fetchone()[0])
            if version > SCHEMA_VERSION:
                raise RuntimeError(f"{self.db_path} has schema version {version}, this code knows {SCHEMA_VERSION}")
            if 0 < version < SCHEMA_VERSION:  # an older catalog: migrate it in place
                for v in range(version, SCHEMA_VERSION):
                    conn.execute(_MIGRATIONS[v])
            if version < SCHEMA_VERSION:
                for statement in _SCHEMA.split(";"):
                    if statement.strip():
                        conn.execute(statement)
                conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

    # -- paths ------------------------------------------------------------------------------

    def relpath(self, path: str | os.PathLike[str]) -> str:
        """``path`` relative to the data dir (POSIX form); relative input is taken relative to it.

        Raises:
            ValueError: If the path (after resolving ``..`` and symlinks) is outside the data dir.
        """
        p = Path(path).expanduser()
        resolved = (p if p.is_absolute() else self.root / p).resolve()
        if resolved == self.root or not resolved.is_relative_to(self.root):
            raise ValueError(f"path {os.fspath(path)!r} is not inside the data dir {self.root}")
        return resolved.relative_to(self.root).as_posix()

    def _entry(self, row: sqlite3.Row) -> CatalogEntry:
        rel = str(row["path"])
        abs_path = (self.root / rel).resolve()
        if not abs_path.is_relative_to(self.root):
            raise ValueError(f"catalogued path {rel!r} of run {row['run_id']} escapes {self.root}")
        return CatalogEntry(
            run_id=row["run_id"],
            started_utc=row["started_utc"],
            plan_kind=row["plan_kind"],
            controller=row["controller"],
            status=row["status"],
            duration_s=row["duration_s"],
            seed=row["seed"],
            path=abs_path,
            relpath=rel,
            metrics=json.loads(row["metrics_json"]),
            meta=RunMeta.model_validate_json(row["meta_json"]),
        )

    # -- API --------------------------------------------------------------------------------

    def add(self, meta: RunMeta, path: str | os.PathLike[str], *, replace: bool = False) -> CatalogEntry:
        """Catalogue a run whose file is (or will be) at ``path`` inside the data dir.

        Args:
            meta: The run's metadata; its status and metrics fill the columns.
            path: The run file, absolute or relative to the data dir; need not exist yet.
            replace: Overwrite an existing row with the same run_id instead of raising.

        Raises:
            ValueError: If the path escapes the data dir, or the run_id is already catalogued and
                ``replace`` is False.
        """
        rel = self.relpath(path)
        verb = "INSERT OR REPLACE" if replace else "INSERT"
        sql = f"{verb} INTO runs ({', '.join(_COLUMNS)}) VALUES ({', '.join('?' * len(_COLUMNS))})"
        try:
            with self._write() as conn:
                conn.execute(sql, _row_values(meta, rel))
                row = conn.execute("SELECT * FROM runs WHERE run_id = ?", (meta.run_id,)).fetchone()
        except sqlite3.IntegrityError as exc:
            raise ValueError(f"run {meta.run_id!r} is already in the catalog") from exc
        return self._entry(row)

    def add_many(self, metas: builtins.list[RunMeta], path: str | os.PathLike[str]) -> int:
        """Catalogue many runs sharing one file (a sweep's points and its summary), in one transaction."""
        rel = self.relpath(path)
        sql = f"INSERT INTO runs ({', '.join(_COLUMNS)}) VALUES ({', '.join('?' * len(_COLUMNS))})"
        try:
            with self._write() as conn:
                conn.executemany(sql, (_row_values(m, rel) for m in metas))
        except sqlite3.IntegrityError as exc:
            raise ValueError(f"a run of this batch is already in the catalog: {exc}") from exc
        return len(metas)

    def update(
        self,
        run_id: str,
        *,
        status: RunStatus | None = None,
        metrics: dict[str, Any] | None = None,
        duration_s: float | None = None,
    ) -> CatalogEntry:
        """Change a run's status, metrics and/or duration (row and its meta_json alike).

        Only the catalog changes; call ``runfile.update_meta`` too to keep the file in step.

        Raises:
            KeyError: If the run is not catalogued.
            pydantic.ValidationError: On an invalid status or duration.
        """
        changes: dict[str, Any] = {}
        if status is not None:
            changes["status"] = status
        if metrics is not None:
            changes["metrics"] = metrics
        if duration_s is not None:
            changes["duration_s"] = duration_s
        with self._write() as conn:
            row = conn.execute("SELECT path, meta_json FROM runs WHERE run_id = ?", (run_id,)).fetchone()
            if row is None:
                raise KeyError(run_id)
            old = RunMeta.model_validate_json(row["meta_json"])
            new = RunMeta.model_validate({**old.model_dump(), **changes})
            values = _row_values(new, row["path"])
            assignments = ", ".join(f"{c} = ?" for c in _COLUMNS[1:])
            conn.execute(f"UPDATE runs SET {assignments} WHERE run_id = ?", (*values[1:], run_id))
            row = conn.execute("SELECT * FROM runs WHERE run_id = ?", (run_id,)).fetchone()
        return self._entry(row)

    def get(self, run_id: str) -> CatalogEntry | None:
        """The catalogued run, or None if there is none with this id."""
        row = self._row("SELECT * FROM runs WHERE run_id = ?", (run_id,))
        return None if row is None else self._entry(row)

    def list(
        self,
        plan_kind: str | None = None,
        controller: str | None = None,
        status: str | None = None,
        limit: int | None = None,
        *,
        sweep_id: str | None = None,
        with_sweeps: bool = False,
        campaign_id: str | None = None,
        joint: str | None = None,
        order_by: str = "started_utc",
        descending: bool = True,
    ) -> builtins.list[CatalogEntry]:
        """Catalogued runs matching all given filters, newest first by default.

        Args:
            plan_kind, controller, status: Exact-match filters; None matches anything.
            sweep_id: Only the points of this sweep. Without it, sweep points are left out
                unless ``with_sweeps`` (a 10 000-point sweep would bury the experiments).
            campaign_id: Only the runs of this campaign (its queue's).
            joint: Only the runs on this joint of a rig (their signals are that joint's).
            limit: At most this many runs.
            order_by: A column of ``SORTABLE_COLUMNS``, e.g. ``"overshoot_pct"``; NULLs come last.
            descending: Sort direction; ties are broken by run_id in the same direction.
        """
        if order_by not in SORTABLE_COLUMNS:
            raise ValueError(f"cannot order by {order_by!r}; choose from {sorted(SORTABLE_COLUMNS)}")
        where: builtins.list[str] = []
        args: builtins.list[Any] = []
        exact = (("plan_kind", plan_kind), ("controller", controller), ("status", status),
                 ("campaign_id", campaign_id), ("joint", joint))  # fmt: skip
        for column, value in exact:
            if value is not None:
                where.append(f"{column} = ?")
                args.append(value)
        if sweep_id is not None:
            where.append("sweep_id = ?")
            args.append(sweep_id)
        elif not with_sweeps:
            where.append("sweep_id IS NULL")
        direction = "DESC" if descending else "ASC"
        sql = "SELECT * FROM runs"
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += f" ORDER BY {order_by} IS NULL, {order_by} {direction}, run_id {direction}"
        if limit is not None:
            sql += " LIMIT ?"
            args.append(int(limit))
        rows = self._rows(sql, args)
        return [self._entry(r) for r in rows]

    def remove(self, run_id: str, *, delete_file: bool = False) -> bool:
        """Drop a run from the catalog (and its file if ``delete_file``); False if it was absent."""
        with self._write() as conn:
            row = conn.execute("SELECT path FROM runs WHERE run_id = ?", (run_id,)).fetchone()
            if row is None:
                return False
            conn.execute("DELETE FROM runs WHERE run_id = ?", (run_id,))
        if delete_file:
            path = (self.root / row["path"]).resolve()
            if path.is_relative_to(self.root):
                path.unlink(missing_ok=True)
        return True

    def __len__(self) -> int:
        """Number of catalogued runs."""
        return int(self._rows("SELECT COUNT(*) FROM runs")[0][0])
