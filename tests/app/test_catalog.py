"""The run catalog: round trip with real run files, filters, concurrency, path safety."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import sqlite3
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app import database as _sqlite
from app.experiments.catalog import (
    CATALOG_FILENAME,
    HEADLINE_METRICS,
    Catalog,
    data_dir,
    run_path,
    runs_dir,
)
from app.experiments.metrics import compute_metrics
from app.experiments.runfile import RunMeta, read_meta, update_meta, write_run


def make_meta(run_id: str, started_utc: str, **overrides: Any) -> RunMeta:
    fields: dict[str, Any] = {
        "run_id": run_id,
        "plan_kind": "step",
        "controller": "pid-zn",
        "started_utc": started_utc,
        "duration_s": 1.0,
        "sample_rate_hz": 2000.0,
    }
    fields.update(overrides)
    return RunMeta.model_validate(fields)


def record_run(root: Path, meta: RunMeta) -> Path:
    """A real run file with real metrics, as the runner would write it."""
    t = np.arange(2000) / 2000.0
    ref = np.where(t >= 0.1, 0.4, 0.0)
    y = np.where(t >= 0.1, 0.4 * (1.0 - np.exp(-(t - 0.1) / 0.05)), 0.0)
    metrics = compute_metrics(t, ref, y, np.zeros_like(t), step_times_s=(0.1,))
    meta = meta.model_copy(update={"metrics": metrics, "status": "completed"})
    return write_run(run_path(root, meta.run_id), meta, {"t_s": t, "reference_rad": ref, "angle_rad": y})


def test_data_dir_from_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SOFTARM_DATA_DIR", raising=False)
    monkeypatch.chdir(tmp_path)
    assert data_dir() == tmp_path.resolve() / "data"
    monkeypatch.setenv("SOFTARM_DATA_DIR", str(tmp_path / "elsewhere"))
    assert data_dir() == (tmp_path / "elsewhere").resolve()
    assert Catalog().root == (tmp_path / "elsewhere").resolve()
    assert runs_dir(tmp_path / "x") == (tmp_path / "x").resolve() / "runs"
    assert run_path(tmp_path / "x", "r1") == (tmp_path / "x").resolve() / "runs" / "r1.h5"


def test_schema(tmp_path: Path) -> None:
    Catalog(tmp_path)
    Catalog(tmp_path)  # opening again keeps the schema
    assert (tmp_path / "runs").is_dir()
    with sqlite3.connect(tmp_path / CATALOG_FILENAME) as conn:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert conn.execute("PRAGMA user_version").fetchone()[0] == 4
        columns = {row[1]: row[2] for row in conn.execute("PRAGMA table_info(runs)")}
    for c in ("run_id", "started_utc", "plan_kind", "controller", "status", "duration_s", "seed", "path"):
        assert c in columns
    assert all(columns[m] == "REAL" for m in HEADLINE_METRICS)
    assert {"metrics_json", "meta_json", "sweep_id", "campaign_id", "joint"} <= set(columns)


def test_a_version_1_catalog_is_migrated_and_keeps_its_runs(tmp_path: Path) -> None:
    cat = Catalog(tmp_path)
    cat.add(make_meta("old", "2025-01-01T10:00:00Z"), tmp_path / "runs" / "old.h5")
    cat.close()
    with sqlite3.connect(tmp_path / CATALOG_FILENAME) as conn:  # back to what version 1 had
        conn.execute("DROP INDEX runs_sweep")
        conn.execute("DROP INDEX runs_campaign")
        conn.execute("DROP INDEX runs_joint")
        conn.execute("ALTER TABLE runs DROP COLUMN sweep_id")
        conn.execute("ALTER TABLE runs DROP COLUMN campaign_id")
        conn.execute("ALTER TABLE runs DROP COLUMN joint")
        conn.execute("PRAGMA user_version = 1")
    cat = Catalog(tmp_path)
    assert [e.run_id for e in cat.list()] == ["old"]
    points = [make_meta(f"sw-{i}", "2025-01-02T10:00:00Z", sweep_id="sw")
              for i in range(3)]  # fmt: skip
    (tmp_path / "sweeps").mkdir()
    assert cat.add_many(points, tmp_path / "sweeps" / "sw.csv") == 3
    assert [e.run_id for e in cat.list()] == ["old"]  # sweep points stay out of the runs list
    assert sorted(e.run_id for e in cat.list(sweep_id="sw")) == ["sw-0", "sw-1", "sw-2"]
    assert len(cat.list(with_sweeps=True)) == 4
    cat.add(make_meta("queued", "2025-01-03T10:00:00Z", campaign_id="C1", campaign_item=2), tmp_path / "runs" / "q.h5")
    assert [(e.run_id, e.meta.campaign_item) for e in cat.list(campaign_id="C1")] == [("queued", 2)]
    cat.add(make_meta("on-a-joint", "2025-01-04T10:00:00Z", joint="second"), tmp_path / "runs" / "j.h5")
    assert [e.run_id for e in cat.list(joint="second")] == ["on-a-joint"] and cat.list(joint="first") == []


def test_round_trip_with_files(tmp_path: Path) -> None:
    cat = Catalog(tmp_path)
    specs = [
        ("r1", "2025-01-01T10:00:00Z", "step", "pid-zn"),
        ("r2", "2025-01-02T10:00:00Z", "sine", "pid-chr"),
        ("r3", "2025-01-03T10:00:00Z", "step", "pi-mbpi"),
        ("r4", "2025-01-04T10:00:00+01:00", "step-load", "pi-mbpi"),  # 09:00Z, still after r3
    ]
    for run_id, started, kind, controller in specs:
        path = record_run(tmp_path, make_meta(run_id, started, plan_kind=kind, controller=controller, seed=3))
        entry = cat.add(read_meta(path), path)
        assert entry.relpath == f"runs/{run_id}.h5"
        assert entry.path == path.resolve()

    assert len(cat) == 4
    assert [e.run_id for e in cat.list()] == ["r4", "r3", "r2", "r1"]
    assert [e.run_id for e in cat.list(plan_kind="step")] == ["r3", "r1"]
    assert [e.run_id for e in cat.list(controller="pi-mbpi")] == ["r4", "r3"]
    assert [e.run_id for e in cat.list(plan_kind="step", controller="pi-mbpi")] == ["r3"]
    assert [e.run_id for e in cat.list(limit=2)] == ["r4", "r3"]
    assert cat.list(status="running") == []

    e = cat.get("r2")
    assert e is not None
    assert (e.plan_kind, e.controller, e.status, e.seed, e.duration_s) == (
        "sine",
        "pid-chr",
        "completed",
        3,
        1.0,
    )
    assert e.meta == read_meta(e.path)
    assert e.metrics["rise_time_s"] == pytest.approx(np.log(9.0) * 0.05, abs=1e-3)
    assert cat.get("nope") is None

    # A running run being finished: catalog and file are updated side by side.
    new_metrics = {**e.metrics, "overshoot_pct": 12.5, "iae": float("nan")}
    updated = cat.update("r2", status="aborted", metrics=new_metrics, duration_s=0.4)
    update_meta(e.path, status="aborted", metrics=updated.metrics, duration_s=0.4)
    got = cat.get("r2")
    assert got is not None and got == updated
    assert (got.status, got.duration_s, got.meta.status) == ("aborted", 0.4, "aborted")
    assert got.metrics["overshoot_pct"] == 12.5 and got.metrics["iae"] is None  # NaN is stored as null
    assert read_meta(got.path).status == "aborted"
    assert [x.run_id for x in cat.list(status="aborted")] == ["r2"]

    # Sorting by a headline column, NULLs last.
    cat.update("r3", metrics={"overshoot_pct": 3.0})
    cat.update("r4", metrics={})
    by_overshoot = cat.list(order_by="overshoot_pct", descending=False)
    assert [x.run_id for x in by_overshoot] == ["r1", "r3", "r2", "r4"]
    with pytest.raises(ValueError, match="order by"):
        cat.list(order_by="path; DROP TABLE runs")

    with pytest.raises(KeyError):
        cat.update("nope", status="completed")
    with pytest.raises(ValueError, match="already"):
        cat.add(got.meta, got.path)
    assert cat.add(got.meta.model_copy(update={"controller": "x"}), got.path, replace=True).controller == "x"

    assert cat.remove("r1") is True
    assert cat.remove("r1") is False
    assert (tmp_path / "runs" / "r1.h5").exists()
    assert cat.remove("r2", delete_file=True) is True
    assert not (tmp_path / "runs" / "r2.h5").exists()
    assert [x.run_id for x in cat.list()] == ["r4", "r3"]


def test_escaping_paths_refused(tmp_path: Path) -> None:
    root = tmp_path / "data"
    cat = Catalog(root)
    meta = make_meta("r1", "2025-01-01T00:00:00Z")
    outside = tmp_path / "outside"
    outside.mkdir()
    (root / "runs" / "link").symlink_to(outside)
    for bad in (
        "../outside/r1.h5",
        tmp_path / "outside" / "r1.h5",
        "runs/../../r1.h5",
        "runs/link/r1.h5",
        root,
    ):
        with pytest.raises(ValueError, match="not inside the data dir"):
            cat.add(meta, bad)
    assert len(cat) == 0
    assert cat.add(meta, "runs/r1.h5").path == root.resolve() / "runs" / "r1.h5"  # relative to the data dir


def _writer(root: str, prefix: str, n: int, barrier: Any) -> None:
    """One of several processes hammering the same catalog (module level, for spawn)."""
    barrier.wait()
    cat = Catalog(root)  # schema creation races too
    for i in range(n):
        run_id = f"{prefix}-{i:04d}"
        cat.add(make_meta(run_id, f"2025-01-01T00:{i // 60:02d}:{i % 60:02d}Z"), f"runs/{run_id}.h5")
        cat.update(run_id, status="completed", metrics={"iae": float(i)})


@pytest.mark.system
def test_concurrent_writers_lose_nothing(tmp_path: Path) -> None:
    root = tmp_path / "fresh"  # the catalog does not exist before the writers start
    ctx = mp.get_context("spawn")
    n, prefixes = 150, ("a", "b")
    barrier = ctx.Barrier(len(prefixes))
    procs = [ctx.Process(target=_writer, args=(str(root), p, n, barrier)) for p in prefixes]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=120)
    assert [p.exitcode for p in procs] == [0, 0]
    entries = Catalog(root).list()
    assert len(entries) == n * len(prefixes)
    assert {e.run_id for e in entries} == {f"{p}-{i:04d}" for p in prefixes for i in range(n)}
    assert all(e.status == "completed" and e.metrics["iae"] == float(e.run_id[-4:]) for e in entries)
    assert not any(name.endswith("-journal") for name in os.listdir(root))


_CLOSE_UNDER_QUERIES = """
import sys, threading, time
from pathlib import Path
from app.experiments.catalog import Catalog
cat = Catalog(Path(sys.argv[1]))
errors = []
def reader():
    try:
        for _ in range(400):
            cat.list()
    except Exception as exc:
        errors.append(repr(exc))
t = threading.Thread(target=reader)
t.start()
while t.is_alive():
    cat.close()
    time.sleep(0.0001)  # let the reader's thread have the GIL back
t.join()
sys.exit(errors[0] if errors else 0)
"""


def test_closing_a_store_never_pulls_a_connection_from_under_another_threads_query(tmp_path: Path) -> None:
    """close() on one thread while another queries: that thread's query ends (once a segfault, when
    two lifespans of one app shared a store); a child process so that a crash fails only this test."""
    cat = Catalog(tmp_path)
    for i in range(50):
        cat.add(make_meta(f"r{i}", "2025-01-01T10:00:00Z"), tmp_path / "runs" / f"r{i}.h5")
    cat.close()
    out = subprocess.run([sys.executable, "-c", _CLOSE_UNDER_QUERIES, str(tmp_path)], capture_output=True,
                         text=True, timeout=120, cwd=Path(__file__).parents[2])  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]


def _open_db_fds(path: Path) -> int:
    fds = Path("/proc/self/fd")
    n = 0
    for fd in fds.iterdir():
        with contextlib.suppress(OSError):
            n += os.readlink(fd) == str(path)
    return n


@contextlib.contextmanager
def _idle_thread_with_a_connection(cat: Catalog) -> Iterator[None]:
    """A live thread that has opened its connection to `cat` and waits (a server's worker thread);
    at the block's end it uses the catalog once more (a new connection after a close) and ends."""
    opened, done = threading.Event(), threading.Event()

    def worker() -> None:
        len(cat)
        opened.set()
        done.wait(10)
        len(cat)

    t = threading.Thread(target=worker)
    t.start()
    assert opened.wait(10)
    try:
        yield
    finally:
        done.set()
        t.join(10)


def test_close_lets_go_of_an_idle_threads_connection(tmp_path: Path) -> None:
    """A server made and stopped leaves no database file open, though its worker threads live on."""
    cat = Catalog(tmp_path)
    cat.close()
    db = (tmp_path / CATALOG_FILENAME).resolve()
    with _idle_thread_with_a_connection(cat):
        assert _open_db_fds(db) == 1
        cat.close()
        assert _open_db_fds(db) == 0
    cat.close()


def test_a_fork_leaves_the_parents_connections_alone_in_the_child(tmp_path: Path) -> None:
    """A forked child (a sweep's pool worker) never closes a connection of its parent's: not the
    forking thread's, not another thread's (whose state the fork frees in the child)."""
    cat = Catalog(tmp_path)
    db = (tmp_path / CATALOG_FILENAME).resolve()
    with _idle_thread_with_a_connection(cat):
        len(cat)
        before = _open_db_fds(db)
        assert before == 2
        read, write = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: what a pool worker would see
            import gc

            gc.collect()  # a connection left without an owner is freed (closed) here, if at all
            held = sum(s.owner == id(cat) for s in _sqlite._SLOTS)
            os.write(write, f"{_open_db_fds(db)} {held}".encode())
            os._exit(0)
        os.waitpid(pid, 0)
        fds, slots = map(int, os.read(read, 32).split())
        os.close(read)
        os.close(write)
    # Both threads' connections still held in the child (SQLite may keep a closed one's fd open
    # while another connection of the process holds locks on the file: the count alone can't tell).
    assert (fds, slots) == (before, 2)
    cat.close()
