"""The recorder's journals on disk: a malformed one is set aside, never stops the others."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.channels import K_T, N_CHANNELS, TICK_HZ
from app.experiments.catalog import Catalog
from app.experiments.runfile import read_run
from app.rt.recorder import Recorder

GOOD = {"run_id": "good", "started_utc": "2024-01-01T00:00:00Z", "plan_kind": "free", "controller": "pid"}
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
