"""The recorder: every live run (plans and free recordings) from the ring to run files.

A process of its own, so the control loop does no disk I/O and a dying API server loses
nothing. Each run is journaled while it lasts (raw samples appended and fsynced at least
every 100 ms); at its end the journal becomes the run's HDF5 file with its metrics and a
catalog entry. If the control process dies, the runs it had open are closed as aborted
with everything up to its last samples; a journal left by a crashed recorder is recovered
the same way on the next start.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from app.channels import CHANNELS, K_T, N_CHANNELS, TICK_HZ
from app.experiments.audit import commands_between, utc_now
from app.experiments.catalog import Catalog, run_path
from app.experiments.plans import Plan, parse_plan
from app.experiments.runfile import RunMeta, new_run_id, write_run
from app.experiments.service import all_metrics
from app.rt import shm

log = logging.getLogger(__name__)

JOURNAL_SUFFIX = ".journal"
META_SUFFIX = ".journal.json"


@dataclass
class _Active:
    """A run being journaled."""

    run_id: str
    meta: dict[str, Any]
    next_index: int
    end: int
    journal: BinaryIO
    rows: int = 0
    last_sync: float = field(default_factory=time.monotonic)


def _atomic_json(path: Path, obj: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj))
    with tmp.open("rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


class Recorder:
    """Follows one control process's runs table and writes every run it lists."""

    def __init__(self, name: str = shm.DEFAULT_NAME, data_dir: Path | None = None, sync_s: float = 0.1) -> None:
        self.name = name
        self.catalog = Catalog(data_dir)
        self.runs_dir = self.catalog.root / "runs"
        self.sync_s = sync_s
        self.seg: shm.SegmentReader | None = None
        self.active: dict[int, _Active] = {}
        self.last_seq = 0
        self._stop = False
        self.written: list[str] = []

    # -- lifecycle -----------------------------------------------------------------------

    def recover(self) -> list[str]:
        """Finish journals a crashed recorder left: each becomes an aborted run."""
        done = []
        for meta_path in sorted(self.runs_dir.glob(f"*{META_SUFFIX}")):
            run_id = meta_path.name[: -len(META_SUFFIX)]
            try:
                meta = json.loads(meta_path.read_text())
            except (OSError, json.JSONDecodeError):
                log.exception("unreadable journal metadata %s", meta_path)
                continue
            self._finalize(run_id, meta, "aborted")
            done.append(run_id)
        return done

    def request_stop(self, *_: object) -> None:
        self._stop = True

    def run(self, poll_s: float = 0.01) -> None:
        """Poll until SIGTERM/SIGINT; then close what is open as aborted."""
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        self.recover()
        while not self._stop:
            try:
                self.step()
            except shm.SegmentError:
                log.exception("segment read failed; retrying")
            time.sleep(poll_s)
        self.close_all("aborted")

    # -- one poll ------------------------------------------------------------------------

    def _attach(self) -> bool:
        if self.seg is not None and self.seg.replaced():
            self._copy_all(self.seg)  # what the dead process left in its ring, then its runs are over
            self.close_all("aborted")
        seg = shm.follow(self.seg, self.name, writable=True)
        if seg is not None and seg is not self.seg:
            # Runs still listed by this control process are picked up from the start of its table.
            self.last_seq = max(0, int(seg.read_state()["run_seq"]) - shm.N_RUNS)
        self.seg = seg
        return seg is not None

    def step(self) -> None:
        """Pick up new runs, journal their new samples, finish the ones that ended."""
        if not self._attach():
            return
        seg = self.seg
        assert seg is not None
        run_seq = int(seg.read_state()["run_seq"])
        for seq in range(self.last_seq + 1, run_seq + 1):
            info = seg.read_run(seq)
            if info is None:
                log.error("run %d left the runs table before it was recorded", seq)
                continue
            self._begin(info)
        self.last_seq = max(self.last_seq, run_seq)
        for seq, act in list(self.active.items()):
            info = seg.read_run(seq)
            if info is not None and info["end"] >= 0:
                act.end = info["end"]
            self._copy(act, seg)
            status = info["status"] if info is not None else "aborted"
            if info is not None and act.end >= 0 and act.next_index >= act.end:
                self._close(seq, status)
        if not seg.writer_alive(max_age_s=1.0):
            self._copy_all(seg)
            self.close_all("aborted")
        self._publish_cursor()

    def _publish_cursor(self) -> None:
        """Tell a faster-than-real-time loop how far the recorder has read (it waits for it)."""
        if self.seg is None or not self.seg.writable:
            return
        nxt = min((a.next_index for a in self.active.values()), default=-1)
        self.seg.header[shm.HeaderWord.RECORDER_NEXT] = nxt

    def _begin(self, info: dict[str, Any]) -> None:
        try:
            doc = json.loads(info["doc"]) if info["doc"] else {}
        except json.JSONDecodeError:
            doc = {"metadata_error": info["doc"][:200]}
        run_id = str(doc.get("run_id") or new_run_id())
        done = self.catalog.get(run_id)
        if done is not None and done.status != "running":
            return  # already written (a recorder restarted while this run was still listed)
        doc["run_id"] = run_id
        doc.setdefault("kind", info["kind"])
        doc["started_utc"] = datetime.now(UTC).isoformat()
        doc["started_utc_audit"] = utc_now()
        assert self.seg is not None
        _, plant = self.seg.read_doc(shm.DOC_PLANT)
        doc["plant_doc"] = json.loads(plant) if plant else {}
        doc["model"] = self.seg.info.get("model", {})
        doc["driver"] = self.seg.info.get("driver", "")
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        _atomic_json(self.runs_dir / f"{run_id}{META_SUFFIX}", doc)
        journal = (self.runs_dir / f"{run_id}{JOURNAL_SUFFIX}").open("ab")
        act = _Active(run_id, doc, info["start"], info["end"], journal)
        self.active[info["seq"]] = act
        self.catalog.add(self._meta(doc, "running", {}, 0.0), run_path(self.catalog.root, run_id), replace=True)
        log.info("recording run %s (%s)", run_id, doc.get("plan_kind", doc["kind"]))

    def _copy(self, act: _Active, seg: shm.SegmentReader) -> None:
        """Append the run's samples that arrived since the last poll; fsync every sync_s."""
        h = seg.head
        stop = h if act.end < 0 else min(h, act.end)
        if stop > act.next_index:
            seg.next_index = act.next_index
            rows, idx, lost = seg.read_new(max_samples=None)
            keep = idx < stop
            if lost:
                log.error("run %s lost %d samples (the recorder fell behind the ring)", act.run_id, lost)
            act.journal.write(np.ascontiguousarray(rows[keep]).tobytes())
            act.rows += int(np.count_nonzero(keep))
            act.next_index = stop
        now = time.monotonic()
        if now - act.last_sync >= self.sync_s:
            act.journal.flush()
            os.fsync(act.journal.fileno())
            act.last_sync = now

    def _copy_all(self, seg: shm.SegmentReader) -> None:
        for act in self.active.values():
            self._copy(act, seg)

    def close_all(self, status: str) -> None:
        for seq in list(self.active):
            self._close(seq, status)

    def _close(self, seq: int, status: str) -> None:
        act = self.active.pop(seq)
        act.journal.flush()
        os.fsync(act.journal.fileno())
        act.journal.close()
        self._finalize(act.run_id, act.meta, status)

    # -- journal → run file ----------------------------------------------------------------

    def _meta(self, doc: dict[str, Any], status: str, metrics: dict[str, Any], duration_s: float) -> RunMeta:
        plant = doc.get("plant_doc", {})
        return RunMeta(
            run_id=doc["run_id"],
            plan=doc.get("plan", {}),
            plan_kind=doc.get("plan_kind", "free"),
            controller=doc.get("controller", ""),
            gains=doc.get("gains", {}),
            plant={**plant.get("params", {}), "driver": doc.get("driver", "")},
            model=doc.get("model", {}),
            seed=doc.get("seed"),
            started_utc=doc["started_utc"],
            duration_s=duration_s,
            status=status,  # type: ignore[arg-type]
            metrics=metrics,
            commands=doc.get("commands", []),
            sample_rate_hz=TICK_HZ,
        )

    def _finalize(self, run_id: str, doc: dict[str, Any], status: str) -> None:
        """Turn a journal into the run's HDF5 file and catalog entry, then drop the journal."""
        journal = self.runs_dir / f"{run_id}{JOURNAL_SUFFIX}"
        raw = journal.read_bytes() if journal.exists() else b""
        whole = len(raw) // (8 * N_CHANNELS) * (8 * N_CHANNELS)  # a torn last row is dropped
        data = np.frombuffer(raw[:whole], dtype="<f8").reshape(-1, N_CHANNELS).copy()
        plan: Plan | None = None
        if doc.get("plan"):
            try:
                plan = parse_plan(doc["plan"])
            except ValueError:
                log.exception("run %s: its plan no longer validates", run_id)
        metrics: dict[str, Any] = {}
        duration = 0.0
        if data.shape[0]:
            data[:, K_T] -= data[0, K_T]
            duration = data.shape[0] / TICK_HZ
            if data.shape[0] >= 2:
                dp_max = float(doc.get("model", {}).get("dp_max", 2.0))
                try:
                    metrics = all_metrics(plan, data, dp_max)
                except (ValueError, IndexError):
                    log.exception("run %s: metrics failed", run_id)
        since = doc.get("started_utc_audit")
        if since:  # the audited commands of the run's time (the API server's log, if there is one)
            doc["commands"] = commands_between(self.catalog.root, since, utc_now())
        meta = self._meta(doc, status, metrics, duration)
        path = run_path(self.catalog.root, run_id)
        write_run(path, meta, {name: data[:, i] for i, name in enumerate(CHANNELS)})
        self.catalog.add(meta, path, replace=True)
        journal.unlink(missing_ok=True)
        (self.runs_dir / f"{run_id}{META_SUFFIX}").unlink(missing_ok=True)
        self.written.append(run_id)
        log.info("run %s %s: %d samples", run_id, status, data.shape[0])


def main(name: str = shm.DEFAULT_NAME, data_dir: Path | None = None) -> int:
    rec = Recorder(name, data_dir)
    rec.run()
    return 0
