"""The recorder's journals on disk: a malformed one is set aside, never stops the others."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.channels import CHANNELS, K_T, N_CHANNELS, TICK_HZ
from app.experiments.catalog import Catalog
from app.experiments.runfile import read_run
from app.rt.recorder import Recorder

GOOD = {"run_id": "good", "started_utc": "2024-01-01T00:00:00Z", "plan_kind": "free", "controller": "pid",
        "channels": list(CHANNELS)}  # fmt: skip
SOURCE = {"segment": "r3-gone", "writer_pid": 1, "boot_ns": 5, "seq": 1, "start_index": 0}

BAD: dict[str, Any] = {
    "a-list": ["run_id", "a-list"],
    "no-run-id": {k: v for k, v in GOOD.items() if k != "run_id"},
    "no-start": {"run_id": "no-start"},
    "gap-without-samples": {**GOOD, "run_id": "gap-without-samples", "gaps": [{"start_index": 0, "t_s": 0.0}]},
    "seq-not-an-int": {**GOOD, "run_id": "seq-not-an-int", "source": {**SOURCE, "seq": "1"}},
    "seq-a-float": {**GOOD, "run_id": "seq-a-float", "source": {**SOURCE, "seq": 1.5}},
    "other-run": {**GOOD, "run_id": "someone-else"},
    "bad-status-fields": {**GOOD, "run_id": "bad-status-fields", "plan_kind": 3},
    "not-json": "{",
    "channels-not-a-list": {**GOOD, "run_id": "channels-not-a-list", "channels": "t_s"},
}


def _journal(runs: Path, run_id: str, meta: object, rows: int = 10) -> None:
    runs.mkdir(parents=True, exist_ok=True)
    data = np.zeros((rows, N_CHANNELS))
    data[:, K_T] = np.arange(rows) / TICK_HZ
    (runs / f"{run_id}.journal").write_bytes(data.tobytes())
    text = meta if isinstance(meta, str) else json.dumps(meta)
    (runs / f"{run_id}.journal.json").write_text(text)


@pytest.mark.parametrize("run_id", sorted(BAD))
def test_a_malformed_journal_is_set_aside_and_the_others_are_recorded(
    run_id: str, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    runs = tmp_path / "runs"
    _journal(runs, run_id, BAD[run_id])
    _journal(runs, "good", {**GOOD, "source": SOURCE, "gaps": [{"start_index": 0, "t_s": 0.0, "samples": "2"}]})
    with caplog.at_level(logging.ERROR, logger="app.rt.recorder"):
        assert Recorder("r3-gone", tmp_path).recover() == ["good"]
    meta, ch = read_run(Catalog(tmp_path).get("good").path)  # type: ignore[union-attr]
    assert meta.status == "aborted" and ch["t_s"].size == 10 and meta.gaps[0].samples == 2
    # The bad one is kept, samples and metadata, under another name, and said so in one line.
    assert (runs / f"{run_id}.journal.bad").stat().st_size == 10 * 8 * N_CHANNELS
    assert (runs / f"{run_id}.journal.json.bad").exists()
    left = sorted(p.name for p in runs.glob("*.journal*"))
    assert left == [f"{run_id}.journal.bad", f"{run_id}.journal.json.bad"]
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and run_id in lines[0] and "set aside" in lines[0] and "\n" not in lines[0]
    # A second recorder finds nothing left to do; one set aside again keeps the first.
    assert Recorder("r3-gone", tmp_path).recover() == []
    _journal(runs, run_id, BAD[run_id])
    Recorder("r3-gone", tmp_path).recover()
    assert (runs / f"{run_id}.journal.json.bad.1").exists() and (runs / f"{run_id}.journal.json.bad").exists()


def test_a_sample_copied_before_the_loop_wrote_the_runs_end_is_not_kept(tmp_path: Path) -> None:
    """The loop publishes the tick that ends a plan, then writes the run's end: a recorder polling
    between the two has copied that sample too; the run keeps exactly [start, end)."""
    import uuid

    from app.channels import N_CHANNELS as N
    from app.rt import shm

    name = f"rec-end-{uuid.uuid4().hex[:6]}"
    w = shm.SegmentWriter(name)
    try:
        for i in range(5):
            w.publish(np.full(N, float(i)))
        doc = np.frombuffer(json.dumps({"run_id": "edge", "plan_kind": "step"}).encode(), dtype=np.uint8)
        w.begin_run(1, shm.RunKind.PLAN, w.head, doc, 0, np.zeros(4))
        w.state[shm.ST["run_seq"]] = 1.0
        for i in range(5, 105):  # the run's 100 samples, then the tick that ends it
            w.publish(np.full(N, float(i)))
        w.publish(np.full(N, 105.0))
        rec = Recorder(name, tmp_path)
        rec.step()  # copies up to the head: 101 samples, the end not yet written
        w.end_run(1, 105, shm.RunStatus.COMPLETED)
        rec.step()
        rec.step()
        meta, ch = read_run(Catalog(tmp_path).get("edge").path)  # type: ignore[union-attr]
        assert meta.status == "completed" and ch["t_s"].size == 100
        np.testing.assert_array_equal(ch["angle_rad"], np.arange(5, 105, dtype=float))  # each sample, once
    finally:
        w.close()


def test_a_journal_of_an_older_softarm_is_read_by_its_channels(tmp_path: Path) -> None:
    """A journal written before journals named their columns (13 channels, segment schema 4) is
    finished with its samples in the right columns, and NaN in the channels it did not have."""
    from app.rt.recorder import LEGACY_CHANNELS

    runs = tmp_path / "runs"
    runs.mkdir()
    rows = 50
    data = np.zeros((rows, len(LEGACY_CHANNELS)))
    data[:, LEGACY_CHANNELS.index("t_s")] = np.arange(rows) / TICK_HZ
    data[:, LEGACY_CHANNELS.index("angle_rad")] = 0.25
    (runs / "old.journal").write_bytes(data.tobytes())
    meta = {k: v for k, v in GOOD.items() if k != "channels"} | {"run_id": "old", "source": SOURCE}
    (runs / "old.journal.json").write_text(json.dumps(meta))
    assert Recorder("r3-gone", tmp_path).recover() == ["old"]
    _, ch = read_run(Catalog(tmp_path).get("old").path)  # type: ignore[union-attr]
    assert ch["t_s"].size == rows and np.all(np.diff(ch["t_s"]) > 0) and np.all(ch["angle_rad"] == 0.25)
    assert np.all(np.isnan(ch["adapt_A_ratio"])) and set(ch) == set(CHANNELS)
