"""The recorder: every live run (plans and free recordings) from the ring to run files.

A process of its own, so the control loop does no disk I/O and a dying API server loses
nothing. Each run is journaled while it lasts (raw samples appended and fsynced at least
every 100 ms); at its end the journal becomes the run's HDF5 file with its metrics and a
catalog entry.

Nothing the ring still holds is lost. A journal's metadata names the segment instance it
comes from (name, writer pid, boot time) and the run's seq and first ring index; a recorder
that restarts resumes each journal of the instance it follows from the ring (next index =
first + the journal's whole rows + known gaps), so the run ends with every sample and the
status the loop gave it. Only a recorder down longer than the ring holds leaves a gap, and
the run file lists it (RunMeta.gaps). If the control process dies, its runs are closed as
the loop ended them (or aborted) with everything its ring still holds. Journals of a dead
instance are finished as aborted runs; a journal another live recorder holds (flock) or of
another live instance sharing this data dir is left alone. A journal whose metadata does not
validate (JournalMeta, then RunMeta) is set aside as `.bad` with its samples, logged, and the
recorder goes on: one bad file never stops the recording of the others. One recorder per
segment (locks.claim_recorder): a second would fight the first over the loop's cursor.
"""

from __future__ import annotations

import contextlib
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
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from app.channels import CHANNELS, K_T, N_CHANNELS, TICK_HZ
from app.control.gains import PRESETS
from app.control.laws import gains_from_vector
from app.errors import one_line, validation_message
from app.experiments.audit import commands_between, utc_now
from app.experiments.catalog import Catalog, run_path
from app.experiments.plans import Plan, metrics_of, parse_plan, rig_metrics
from app.experiments.runfile import RUN_ID_PATTERN, RunGap, RunMeta, new_run_id, write_run
from app.rt import lifeline, locks, shm
from drivers.params import DP_LIMIT_KGCM2

log = logging.getLogger(__name__)

JOURNAL_SUFFIX = ".journal"
META_SUFFIX = ".journal.json"
BAD_SUFFIX = ".bad"  # a journal set aside: its metadata did not validate
ROW_BYTES = 8 * N_CHANNELS
LEGACY_CHANNELS = ("t_s", "reference_rad", "angle_rad", "angle_true_rad", "velocity_rad_s", "dp_cmd_kgcm2",
                   "p1_kgcm2", "p2_kgcm2", "torque_est_nm", "torque_meas_nm", "torque_ref_nm", "inertia_kgm2",
                   "fault")  # fmt: skip
"""A journal's columns when its metadata names none (written before journals said: segment schema
≤ 4). A record of what was, so spelled out: not derived from today's CHANNELS."""


class JournalSource(BaseModel):
    """Where a journal's samples come from: the segment instance and the run's place in its ring."""

    model_config = ConfigDict(strict=True)

    segment: str
    writer_pid: int
    boot_ns: int
    seq: int
    start_index: int = Field(ge=0)


class _PlantDoc(BaseModel):
    params: dict[str, Any] = Field(default_factory=dict)


class JournalMeta(BaseModel):
    """The fields of a journal's metadata the recorder reads back (the rest is checked as RunMeta)."""

    model_config = ConfigDict(extra="allow", strict=True)

    run_id: str = Field(pattern=RUN_ID_PATTERN)
    started_utc: str
    started_utc_audit: str | None = None
    source: JournalSource | None = None
    gaps: list[RunGap] = Field(default_factory=list)
    plant_doc: _PlantDoc = Field(default_factory=_PlantDoc)
    model: dict[str, Any] = Field(default_factory=dict)
    channels: list[str] = Field(default_factory=lambda: list(LEGACY_CHANNELS), min_length=2)


@dataclass
class _Active:
    """A run being journaled; its journal's fd holds the journal's flock."""

    run_id: str
    meta: dict[str, Any]
    start: int  # ring index of the run's first sample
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


def _instance(seg: shm.SegmentReader, seq: int, start: int) -> dict[str, Any]:
    """What a journal records of where its samples come from."""
    return {"segment": seg.name, "writer_pid": seg.writer_pid, "boot_ns": seg.boot_ns, "seq": seq,
            "start_index": start}  # fmt: skip


def _same_instance(src: dict[str, Any], seg: shm.SegmentReader) -> bool:
    return (src.get("segment") == seg.name and src.get("boot_ns") == seg.boot_ns
            and src.get("writer_pid") == seg.writer_pid)  # fmt: skip


def _writer_gone(seg: shm.SegmentReader) -> bool:
    """The control process of this mapping has exited (or its segment was replaced)."""
    return seg.replaced() or not seg.writer_running()


def _instance_live(src: dict[str, Any]) -> bool:
    """True while the segment instance a journal names is still published by a live writer."""
    try:
        seg = shm.SegmentReader(str(src["segment"]), writable=False)
    except (shm.SegmentError, OSError, ValueError, KeyError):
        return False
    try:
        return _same_instance(src, seg) and not _writer_gone(seg)
    finally:
        seg.close()


def _ran_with(seg: shm.SegmentReader, info: dict[str, Any], named: str | None) -> dict[str, Any]:
    """The controller and gains a run ran with, as the loop entered them in its runs table.

    A plan names its controller in its metadata (an open-loop plan names "off"); a free
    recording takes the loop's controller. The gains are the loop's own vector at the run's
    start, decoded for that controller's law, so a preset retuned live is recorded as it ran.
    """
    presets: list[str] = list(seg.info.get("presets", []))
    idx = int(info["controller"])
    loop_controller = presets[idx] if 0 <= idx < len(presets) else None
    controller = named if named in PRESETS else loop_controller
    if controller not in PRESETS:
        return {}
    return {"controller": controller, "gains": gains_from_vector(PRESETS[controller].law, info["gains"])}


class Recorder:
    """Follows one control process's runs table and writes every run it lists."""

    def __init__(
        self, name: str = shm.DEFAULT_NAME, data_dir: Path | None = None, sync_s: float = 0.1, stop_wait_s: float = 2.0
    ) -> None:
        self.name = name
        self.catalog = Catalog(data_dir)
        self.runs_dir = self.catalog.root / "runs"
        self.sync_s = sync_s
        self.stop_wait_s = stop_wait_s  # on stop, how long the loop may take to end the open runs
        self.seg: shm.SegmentReader | None = None
        self.active: dict[int, _Active] = {}
        self._seen_head = -1  # the ring head at the last step's start (−1: none yet)
        self.last_seq = 0
        self.parent_pid: int | None = None  # a supervisor to stop with (app.rt.lifeline)
        self._stop = False
        self.written: list[str] = []

    # -- lifecycle -----------------------------------------------------------------------

    def recover(self) -> list[str]:
        """Resume or finish the journals no live recorder holds; returns the runs finished.

        A journal of the instance this recorder follows resumes from its ring while its run is
        in the runs table; one of another live instance is left to that instance's recorder;
        any other becomes an aborted run with what it holds.
        """
        done = []
        recording = {a.run_id for a in self.active.values()}
        for meta_path in sorted(self.runs_dir.glob(f"*{META_SUFFIX}")):
            run_id = meta_path.name[: -len(META_SUFFIX)]
            if run_id in recording:
                continue
            journal = self._lock_journal(run_id)
            if journal is None:
                continue  # a live recorder is writing it
            try:
                if self._recover_one(run_id, meta_path, journal):
                    done.append(run_id)
            except Exception as exc:  # whatever is wrong with one journal, the others are recorded
                self._set_aside(run_id, journal, exc)
        return done

    def _recover_one(self, run_id: str, meta_path: Path, journal: BinaryIO) -> bool:
        """Resume, leave or finish one journal (held); True if it was finished as a run file."""
        try:
            meta = self._journal_meta(run_id, meta_path.read_text())
        except FileNotFoundError:  # finished by another recorder meanwhile
            self._drop_journal(run_id, journal)
            return False
        src = meta.get("source")
        # Else the ring's rows would not fit its rows (another rig, or an older softarm's channels).
        same_columns = self.seg is not None and meta["channels"] == list(self.seg.columns)
        if src is not None and self.seg is not None and _same_instance(src, self.seg) and same_columns:
            info = self.seg.read_run(src["seq"])
            if info is not None and info["start"] == src["start_index"]:
                self._resume(run_id, meta, info, journal)
                return False
        elif src is not None and _instance_live(src):
            journal.close()  # another softarm's run, live: its own recorder resumes it
            return False
        self._finalize(run_id, meta, "aborted")
        journal.close()
        return True

    def _journal_meta(self, run_id: str, text: str) -> dict[str, Any]:
        """A journal's metadata, validated as the recorder and the run file need it; ValueError if not."""
        meta = json.loads(text)
        if not isinstance(meta, dict):
            raise ValueError(f"journal metadata of run {run_id} is a {type(meta).__name__}, not an object")
        checked = JournalMeta.model_validate(meta)
        if checked.run_id != run_id:
            raise ValueError(f"journal metadata of run {run_id} names run {checked.run_id!r}")
        meta.update(checked.model_dump(include={"gaps", "source", "channels"}))  # as validated (a gap's "3" is 3)
        self._meta(meta, "aborted", {}, 0.0)  # and the run file's metadata would validate
        return meta

    def _set_aside(self, run_id: str, journal: BinaryIO, why: BaseException) -> None:
        """Rename a journal that cannot be recovered (samples, then metadata) to *.bad and say why
        in one line; nothing is deleted."""
        moved = []
        for suffix in (JOURNAL_SUFFIX, META_SUFFIX):  # samples first: a journal without metadata counts as done
            path = self.runs_dir / f"{run_id}{suffix}"
            target = path.with_name(path.name + BAD_SUFFIX)
            n = 0
            while target.exists():  # an earlier one set aside is kept too
                n += 1
                target = path.with_name(f"{path.name}{BAD_SUFFIX}.{n}")
            with contextlib.suppress(OSError):  # gone meanwhile, or not movable: tried again next time
                path.rename(target)
                moved.append(target.name)
        journal.close()
        reason = validation_message(why) if isinstance(why, ValidationError) else one_line(why)
        log.error("run %s: journal cannot be recovered (%s); set aside as %s", run_id, reason, ", ".join(moved))

    def request_stop(self, *_: object) -> None:
        self._stop = True

    def run(self, poll_s: float = 0.01) -> None:
        """Poll until SIGTERM/SIGINT (or the supervisor's death); then finish what is open."""
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        if not self._attach():
            self.recover()  # no segment yet: only journals of instances that are gone
        while not self._stop:
            if lifeline.orphaned(self.parent_pid):
                log.warning("the supervisor (pid %s) is gone: stopping", self.parent_pid)
                break
            try:
                self.step()
            except shm.SegmentError:
                log.exception("segment read failed; retrying")
            time.sleep(poll_s)
        self.drain()

    def drain(self) -> None:
        """On stop: let the loop end the open runs (it stops too when the supervisor dies), copy
        every sample of them its ring holds, and close them; a run still running on a live
        control process is left journaled, for the next recorder to resume."""
        seg = self.seg
        if seg is None:
            return
        deadline = time.monotonic() + self.stop_wait_s
        while True:
            gone = self._advance(seg)
            if not self.active or gone or time.monotonic() > deadline:
                break
            time.sleep(0.01)
        for seq in list(self.active):
            act = self.active.pop(seq)
            log.warning("run %s is still running: left journaled for the next recorder", act.run_id)
            self._sync(act)
            act.journal.close()
        self._publish_cursor(leaving=True)

    # -- one poll ------------------------------------------------------------------------

    def _attach(self) -> bool:
        if self.seg is not None and self.seg.replaced():
            self._advance(self.seg)  # what the dead process left in its ring, then its runs are over
        seg = shm.follow(self.seg, self.name, writable=True)
        if seg is not None and seg is not self.seg:
            # Runs still listed by this control process are picked up from the start of its table.
            self.last_seq = max(0, int(seg.read_state()["run_seq"]) - shm.N_RUNS)
            self.seg = seg
            # Before anything else, a cursor that holds a faster loop until the first step has looked:
            # the oldest sample the ring keeps (a run it lists may have started there).
            self._seen_head = max(0, seg.head - seg.capacity)
            self._publish_cursor()
            self.recover()  # this instance's journals resume first, so no run starts twice
        self.seg = seg
        return seg is not None

    def step(self) -> None:
        """Pick up new runs, journal their new samples, finish the ones that ended."""
        if not self._attach():
            return
        seg = self.seg
        assert seg is not None
        self._seen_head = seg.head  # first: a run the table does not list yet starts here or later
        run_seq = int(seg.read_state()["run_seq"])
        for seq in range(self.last_seq + 1, run_seq + 1):
            info = seg.read_run(seq)
            if info is None:
                log.error("run %d left the runs table before it was recorded", seq)
                continue
            self._begin(info)
        self.last_seq = max(self.last_seq, run_seq)
        self._advance(seg)
        self._publish_cursor()

    def _advance(self, seg: shm.SegmentReader) -> bool:
        """Copy each open run's new samples; close those the loop has ended (with its status).

        If the writer is gone (checked first, so its last samples are copied), every open run is
        closed: as the loop ended it, else aborted. Returns whether it is gone.
        """
        gone = _writer_gone(seg)
        for seq, act in list(self.active.items()):
            info = seg.read_run(seq)
            if info is not None and info["end"] >= 0:
                act.end = info["end"]
            self._copy(act, seg)
            # The loop writes a run's end before its status: wait for both.
            ended = info is not None and act.end >= 0 and act.next_index >= act.end and info["status"] != "running"
            if ended and info is not None:
                self._close(seq, info["status"])
            elif gone:
                self._close(seq, "aborted")
        return gone

    def _publish_cursor(self, leaving: bool = False) -> None:
        """Tell a faster-than-real-time loop how far the recorder has read (it waits for it): the
        oldest sample an open run still needs, else the head it last looked at, since a run the
        loop starts meanwhile is one it has yet to see (finishing the last one took 1.6 s under a
        loaded suite, the ring's span at 10×, and a new run's samples left the ring unseen).
        Its pid beside it: a live recorder is waited for, a dead one is not. `leaving`: neither."""
        if self.seg is None or not self.seg.writable:
            return
        header = self.seg.header
        if leaving:
            header[shm.HeaderWord.RECORDER_NEXT] = -1
            header[shm.HeaderWord.RECORDER_PID] = 0
            return
        header[shm.HeaderWord.RECORDER_PID] = os.getpid()
        header[shm.HeaderWord.RECORDER_NEXT] = min((a.next_index for a in self.active.values()),
                                                   default=self._seen_head)  # fmt: skip

    # -- journals ------------------------------------------------------------------------

    def _lock_journal(self, run_id: str) -> BinaryIO | None:
        """The run's journal, open and flock'd (created if missing); None while another recorder holds it."""
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        fd = locks.open_locked(self.runs_dir / f"{run_id}{JOURNAL_SUFFIX}")
        return None if fd is None else os.fdopen(fd, "r+b")

    def _drop_journal(self, run_id: str, journal: BinaryIO) -> None:
        """A journal without metadata (its run was finished): remove it, still holding its lock."""
        (self.runs_dir / f"{run_id}{JOURNAL_SUFFIX}").unlink(missing_ok=True)
        journal.close()

    def _resume(self, run_id: str, meta: dict[str, Any], info: dict[str, Any], journal: BinaryIO) -> None:
        """Go on journaling a run from the ring, right after the journal's last whole row."""
        size = os.fstat(journal.fileno()).st_size
        rows = size // ROW_BYTES
        if size != rows * ROW_BYTES:
            journal.truncate(rows * ROW_BYTES)  # a torn last row is cut (it is read again)
        journal.seek(0, os.SEEK_END)
        skipped = sum(int(g["samples"]) for g in meta.get("gaps", []))
        act = _Active(run_id, meta, info["start"], info["start"] + rows + skipped, info["end"], journal, rows)
        self.active[info["seq"]] = act
        log.info("resuming run %s at ring index %d (%d samples journaled)", run_id, act.next_index, rows)

    def _begin(self, info: dict[str, Any]) -> None:
        if info["seq"] in self.active:
            return  # resumed from its journal
        try:
            doc = json.loads(info["doc"]) if info["doc"] else {}
        except json.JSONDecodeError:
            doc = None
        if not isinstance(doc, dict):
            doc = {"metadata_error": info["doc"][:200]}
        run_id = str(doc.get("run_id") or new_run_id())
        journal = self._lock_journal(run_id)
        if journal is None:
            log.warning("run %s is being recorded by another recorder", run_id)
            return
        # Looked up with the journal held: a recorder finishing the run meanwhile has let go of it.
        done = self.catalog.get(run_id)
        if done is not None and done.status != "running":
            self._drop_journal(run_id, journal)  # already written (this run was still listed)
            return
        journal.truncate(0)  # a journal without metadata holds no samples yet
        assert self.seg is not None
        doc["run_id"] = run_id
        doc.setdefault("kind", info["kind"])
        doc["started_utc"] = datetime.now(UTC).isoformat()
        doc["started_utc_audit"] = utc_now()
        _, plant = self.seg.read_doc(shm.DOC_PLANT)
        joint = info["joint"] if 0 <= info["joint"] < len(self.seg.joints) else 0  # the plan's joint
        plant_doc = json.loads(plant) if plant else {}
        doc["plant_doc"] = (plant_doc.get("joints") or [plant_doc])[joint] if joint else plant_doc  # its plant
        doc.update(self.seg.model_doc(joint))  # its controller-side model now, and its calibration
        _, models = self.seg.read_doc(shm.DOC_MODEL)
        if models and len(self.seg.joints) > 1:  # and every joint's
            doc["joints_models"] = json.loads(models).get("joints", [])
        doc["driver"] = self.seg.info.get("driver", "")
        doc["source"] = _instance(self.seg, info["seq"], info["start"])
        doc["channels"] = list(self.seg.columns)  # the journal's columns: a later softarm reads them by name
        joints = list(self.seg.joints)
        if len(joints) > 1 or "rig" in self.seg.info:  # a rig's run: its joints, the one its plan targets
            doc["joints"] = joints
            doc["joint"] = joints[info["joint"]] if 0 <= info["joint"] < len(joints) else joints[0]
            doc["rig"] = self.seg.info.get("rig")
        doc.update(_ran_with(self.seg, info, doc.get("controller")))
        _atomic_json(self.runs_dir / f"{run_id}{META_SUFFIX}", doc)
        act = _Active(run_id, doc, info["start"], info["start"], info["end"], journal)
        self.active[info["seq"]] = act
        self.catalog.add(self._meta(doc, "running", {}, 0.0), run_path(self.catalog.root, run_id), replace=True)
        log.info("recording run %s (%s)", run_id, doc.get("plan_kind", doc["kind"]))

    def _copy(self, act: _Active, seg: shm.SegmentReader) -> None:
        """Append the run's samples that arrived since the last poll; fsync every sync_s.

        Samples the ring no longer holds (the recorder was down, or fell behind) become a gap
        in the run's metadata, saved before anything after them is written.
        """
        if act.end >= 0 and act.next_index > act.end:
            self._cut_past_end(act)
        h = seg.head
        stop = h if act.end < 0 else min(h, act.end)
        if stop > act.next_index:
            seg.next_index = act.next_index
            rows, idx, _ = seg.read_new(max_samples=None)
            keep = idx < stop
            rows, idx = rows[keep], idx[keep]
            if idx.size < stop - act.next_index:
                rows, idx = self._gaps(act, rows, idx, stop)
            act.journal.write(np.ascontiguousarray(rows).tobytes())
            act.rows += idx.size
            act.next_index = stop
        if time.monotonic() - act.last_sync >= self.sync_s:
            self._sync(act)

    @staticmethod
    def _cut_past_end(act: _Active) -> None:
        """Drop the samples copied past the run's end: the loop publishes the sample that ends a
        plan before it writes the end, so a poll between the two copies one sample too many."""
        extra = act.next_index - act.end
        act.journal.flush()
        act.rows -= extra
        act.journal.truncate(act.rows * ROW_BYTES)
        act.journal.seek(0, os.SEEK_END)
        act.next_index = act.end

    def _gaps(
        self, act: _Active, rows: npt.NDArray[np.float64], idx: npt.NDArray[np.int64], stop: int
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
        """Record the spans of [next_index, stop) that idx lacks; write the rows before each first."""
        missing = np.setdiff1d(np.arange(act.next_index, stop), idx, assume_unique=True)
        spans = np.split(missing, np.flatnonzero(np.diff(missing) != 1) + 1)
        gaps: list[dict[str, Any]] = act.meta.setdefault("gaps", [])
        for span in spans:
            first, n = int(span[0]), int(span.size)
            before = idx < first
            act.journal.write(np.ascontiguousarray(rows[before]).tobytes())
            act.rows += int(np.count_nonzero(before))
            rows, idx = rows[~before], idx[~before]
            self._sync(act)  # the journal holds exactly the rows before the gap: resuming stays aligned
            last = gaps[-1] if gaps else None
            if last is not None and last["start_index"] + last["samples"] == first:
                last["samples"] += n
            else:
                gaps.append({"start_index": first, "t_s": (first - act.start) / TICK_HZ, "samples": n})
            _atomic_json(self.runs_dir / f"{act.run_id}{META_SUFFIX}", act.meta)
            log.error("run %s: %d samples from ring index %d are lost (the ring no longer held them)",
                      act.run_id, n, first)  # fmt: skip
        return rows, idx

    def _sync(self, act: _Active) -> None:
        act.journal.flush()
        os.fsync(act.journal.fileno())
        act.last_sync = time.monotonic()

    def _close(self, seq: int, status: str) -> None:
        act = self.active.pop(seq)
        self._sync(act)
        self._finalize(act.run_id, act.meta, status)  # still holding the journal's lock
        act.journal.close()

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
            calibration=doc.get("calibration"),
            seed=doc.get("seed"),
            started_utc=doc["started_utc"],
            duration_s=duration_s,
            status=status,  # type: ignore[arg-type]
            metrics=metrics,
            commands=doc.get("commands", []),
            sample_rate_hz=TICK_HZ,
            gaps=doc.get("gaps", []),
            campaign_id=(doc.get("campaign") or {}).get("id"),
            campaign_item=(doc.get("campaign") or {}).get("item"),
            rig=doc.get("rig"),
            joint=doc.get("joint"),
        )

    def _finalize(self, run_id: str, doc: dict[str, Any], status: str) -> None:
        """Turn a journal into the run's HDF5 file and catalog entry, then drop the journal."""
        journal = self.runs_dir / f"{run_id}{JOURNAL_SUFFIX}"
        raw = journal.read_bytes() if journal.exists() else b""
        columns = list(doc.get("channels") or CHANNELS)
        joints = [str(j) for j in doc.get("joints") or [""]]
        target = str(doc.get("joint") or joints[0])
        prefix = len(joints) > 1
        each = {j: _columns(raw, columns, f"{j}." if prefix else "") for j in joints}
        data = each[target] if target in each else next(iter(each.values()))
        plan: Plan | None = None
        if doc.get("plan"):
            try:
                plan = parse_plan(doc["plan"])
            except ValueError:
                log.exception("run %s: its plan no longer validates", run_id)
        metrics: dict[str, Any] = {}
        src = doc.get("source") or {}
        gaps = doc.get("gaps", [])
        duration = (data.shape[0] + sum(g["samples"] for g in gaps)) / TICK_HZ  # a gap is run time too
        if data.shape[0]:
            # Run time 0 is the run's first sample, even if a gap took it: the t_s column jumps at each gap.
            lead = sum(g["samples"] for g in gaps if g["start_index"] == src.get("start_index"))
            t0 = data[0, K_T] - lead / TICK_HZ
            for chans in each.values():  # every joint's own copy of the time
                chans[:, K_T] -= t0
            if data.shape[0] >= 2:
                try:
                    metrics = metrics_of(plan, data, _dp_max(doc, target))
                    if len(joints) > 1:
                        held = {j: (each[j], _dp_max(doc, j)) for j in joints}
                        metrics = rig_metrics(metrics, target, held)
                except (ValueError, IndexError):
                    log.exception("run %s: metrics failed", run_id)
        since = doc.get("started_utc_audit")
        if since:  # the audited commands of the run's time (the API server's log, if there is one)
            segment = str(src.get("segment", self.name))  # commands sent to this run's segment
            doc["commands"] = commands_between(self.catalog.root, since, utc_now(), segment=segment)
        meta = self._meta(doc, status, metrics, duration)
        path = run_path(self.catalog.root, run_id)
        others = {j: {name: chans[:, i] for i, name in enumerate(CHANNELS)} for j, chans in each.items() if j != target}
        write_run(path, meta, {name: data[:, i] for i, name in enumerate(CHANNELS)}, others or None)
        self.catalog.add(meta, path, replace=True)
        (self.runs_dir / f"{run_id}{META_SUFFIX}").unlink(missing_ok=True)  # first: a journal without it is done
        journal.unlink(missing_ok=True)
        self.written.append(run_id)
        log.info("run %s %s: %d samples", run_id, status, data.shape[0])


def main(name: str = shm.DEFAULT_NAME, data_dir: Path | None = None) -> int:
    """`softarm record`: refuses (UsageError) a segment another recorder records."""
    claim = locks.claim_recorder(name)
    try:
        rec = Recorder(name, data_dir)
        rec.parent_pid = lifeline.supervisor_pid()  # stop (writing what it can) when the supervisor dies
        rec.run()
    finally:
        claim.release()
    return 0


def _columns(raw: bytes, channels: list[str], prefix: str = "") -> npt.NDArray[np.float64]:
    """A journal's whole rows (a torn last row dropped) as this softarm's channels of one joint (a
    rig's: those named `<prefix><channel>`): each column found by its name in the journal's
    `channels`, one it lacks NaN (a journal of an older one)."""
    width = len(channels)
    rows = len(raw) // (8 * width)
    journaled = np.frombuffer(raw[: rows * 8 * width], dtype="<f8").reshape(rows, width)
    data = np.full((rows, N_CHANNELS), np.nan)
    for i, name in enumerate(CHANNELS):
        if prefix + name in channels:
            data[:, i] = journaled[:, channels.index(prefix + name)]
    return data


def _dp_max(doc: dict[str, Any], joint: str) -> float:
    """A joint's Δp limit as its model in force says (a rig's joints' models: the model document's list)."""
    for entry in doc.get("joints_models") or []:
        if isinstance(entry, dict) and entry.get("joint") == joint:
            return float((entry.get("model") or {}).get("dp_max", DP_LIMIT_KGCM2))
    return float(doc.get("model", {}).get("dp_max", DP_LIMIT_KGCM2))
