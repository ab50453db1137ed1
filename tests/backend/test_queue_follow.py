"""The queue runner following its active entry, case by case, against a fake control process.

The system tests (tests/system/test_queue.py) prove the whole path with real processes; these
pin every branch of what the runner concludes from the loop's runs table, its boot stamp and
the catalog: started, still starting, completed, tripped, aborted, a row scrolled out of the
table, a control process gone before or after the recorder closed the run.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

import backend.queue as queue_mod
from app.campaigns.model import parse_campaign
from app.campaigns.store import Entry
from app.control.layout import FAULT_NAMES, Fault
from app.experiments.audit import AuditLog
from app.experiments.catalog import run_path
from app.experiments.runfile import RunMeta
from app.rt.client import Command, Trip
from app.rt.commands import Cmd
from app.settings import Settings
from backend.calibration_job import CalibrationJobs
from backend.context import Services
from backend.control import ControlLink
from backend.events import EventBus
from backend.lease import LeaseManager
from backend.queue import LoopPace, QueueRunner
from backend.sweeps import SweepJobs

BOOT = 111


@dataclass
class FakeSeg:
    """The part of a segment the runner reads while following: its boot stamp and runs table."""

    boot_ns: int = BOOT
    rows: dict[int, dict[str, Any]] = field(default_factory=dict)
    stopping: bool = False  # the control process has begun to stop (shm.HeaderWord.STOPPING)
    joints: tuple[str, ...] = ("",)  # the testbed's one joint

    def read_run(self, seq: int) -> dict[str, Any] | None:
        return self.rows.get(seq)

    def joint_index(self, name: str | None) -> int:
        return 0 if name is None else self.joints.index(name)

    def joint_row(self, row: Any, joint: int = 0) -> Any:
        return row


@dataclass
class FakeClient:
    """A control process as the runner sees it: its state record and its segment."""

    seg: FakeSeg = field(default_factory=FakeSeg)
    st: dict[str, float] = field(default_factory=lambda: {"plan_run": 0.0, "plan_active": 0.0, "fault": 0.0})

    def state(self) -> dict[str, float]:
        return dict(self.st)

    def fault_name(self, code: float) -> str:
        return FAULT_NAMES[Fault(int(code))]

    def trip(self) -> Trip | None:
        """The trip as the loop describes it (the state's fault, at 1.5 s of its time)."""
        fault = int(self.st["fault"])
        return Trip(fault, self.fault_name(fault), 1.5, "the encoder froze") if fault else None

    def row(self, seq: int, run_id: str, status: str) -> None:
        """Put run `run_id` in row `seq` of the runs table with `status`."""
        self.seg.rows[seq] = {"seq": seq, "status": status, "doc": json.dumps({"run_id": run_id})}


@pytest.fixture
def runner(tmp_path: Path) -> Iterator[QueueRunner]:
    settings = Settings(segment="softarm-follow-unused", data_dir=tmp_path, lease_s=30.0)
    services = Services(settings=settings, link=ControlLink(settings.segment), leases=LeaseManager(30.0),
                        audit=AuditLog(tmp_path, segment=settings.segment), events=EventBus(),
                        sweeps=SweepJobs(tmp_path), calibration=CalibrationJobs())  # fmt: skip
    r = QueueRunner(services)
    yield r
    r.store.close()
    r.catalog.close()
    services.audit.close()


def _sent(runner: QueueRunner, *, requeue: bool = False, boot_ns: int = BOOT, running: int | None = 3) -> Entry:
    """The first entry of a one-item campaign as the runner leaves it after a send: starting, then
    running as plan_run `running` (None: still starting, the ack not seen)."""
    item = {"plan": {"kind": "step", "duration_s": 2.0}, "controller": "pi-mbpi", "repeat": 2}
    campaign = parse_campaign({"name": "c", "requeue_interrupted": requeue, "items": [item]})
    _, entries = runner.store.add(campaign, "tester")
    entry = entries[0]
    assert runner.store.mark_starting(entry.entry_id, "run-a", boot_ns)
    if running is not None:
        assert runner.store.mark_running(entry.entry_id, running)
    got = runner.store.get(entry.entry_id)
    assert got is not None
    return got


def follow(runner: QueueRunner, client: FakeClient, entry: Entry) -> Entry:
    """One look of the runner at `entry`; the entry as the store has it after."""
    asyncio.run(runner._follow(client, entry))  # type: ignore[arg-type]
    got = runner.store.get(entry.entry_id)
    assert got is not None
    return got


def catalogue(runner: QueueRunner, run_id: str, status: str) -> None:
    """The recorder's entry of `run_id` in the catalog (as it writes it when it closes a run)."""
    meta = RunMeta.model_validate({"run_id": run_id, "plan_kind": "step", "controller": "pi-mbpi",
                                   "started_utc": "2026-12-22T00:00:00Z", "duration_s": 2.0,
                                   "sample_rate_hz": 2000.0, "status": status})  # fmt: skip
    runner.catalog.add(meta, run_path(runner.catalog.root, run_id))


def test_a_running_plan_is_left_running(runner: QueueRunner) -> None:
    client = FakeClient()
    client.st.update(plan_run=3, plan_active=1)
    client.row(3, "run-a", "running")
    entry = follow(runner, client, _sent(runner))
    assert entry.status == "running"
    assert "running c item 0" in runner.status


def test_a_completed_plan_completes_its_entry_and_the_queue_goes_on(runner: QueueRunner) -> None:
    client = FakeClient()
    client.st.update(plan_run=3)
    client.row(3, "run-a", "completed")
    entry = follow(runner, client, _sent(runner))
    assert entry.status == "completed"
    assert runner.store.state().stopped is None and runner.store.next_queued() is not None


@pytest.mark.parametrize(
    ("fault", "status", "why"),
    [
        (int(Fault.FROZEN_ENCODER), "failed", "tripped: frozen-encoder at 1.500 s: the encoder froze"),
        (0, "aborted", "aborted"),
    ],
)
def test_a_plan_ended_short_ends_its_entry_and_stops_the_queue_saying_why(runner: QueueRunner, fault: int,
                                                                           status: str, why: str) -> None:  # fmt: skip
    """A trip fails the entry with the fault; an abort without one aborts it."""
    client = FakeClient()
    client.st.update(plan_run=3, fault=fault)
    client.row(3, "run-a", "aborted")
    entry = follow(runner, client, _sent(runner))
    assert entry.status == status and entry.detail == why
    assert runner.store.state().stopped == f"c item 0 (run run-a) {why}"


def test_an_operators_stop_reason_is_kept_over_the_runs_end(runner: QueueRunner) -> None:
    client = FakeClient()
    client.st.update(plan_run=3)
    client.row(3, "run-a", "aborted")
    runner.store.set_state(stopped="aborted by the operator")
    follow(runner, client, _sent(runner))
    assert runner.store.state().stopped == "aborted by the operator"


def test_an_entry_whose_start_the_loop_took_is_marked_running(runner: QueueRunner) -> None:
    """A server killed between the send and the ack: the loop's row says the run started."""
    client = FakeClient()
    client.st.update(plan_run=5, plan_active=1)
    client.row(5, "run-a", "running")
    entry = follow(runner, client, _sent(runner, running=None))
    assert entry.status == "running" and entry.plan_run == 5
    # The audit log says it was applied after all (an ack that came too late recorded an error).
    applied = runner.services.audit.list(action="queue.experiment")
    assert [(a["outcome"], a["request"]["campaign"]["entry"]) for a in applied] == [("applied", entry.entry_id)]
    assert "found running in the loop as run-a" in applied[0]["detail"]


def test_a_start_the_loop_never_took_is_requeued_after_the_grace(runner: QueueRunner,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    client = FakeClient()
    entry = _sent(runner, running=None)
    assert follow(runner, client, entry).status == "starting"  # perhaps still in the mailbox
    monkeypatch.setattr(queue_mod, "TAKE_GRACE_S", 0.0)
    again = follow(runner, client, entry)
    assert again.status == "queued" and again.run_id is None
    assert runner.store.state().stopped is None


def test_a_row_that_scrolled_out_of_the_table_ends_by_the_catalog(runner: QueueRunner) -> None:
    client = FakeClient()
    client.st.update(plan_run=40)  # 16 rows are kept: row 3 is long gone
    entry = _sent(runner)
    assert follow(runner, client, entry).status == "running"
    assert "waiting for the recorder" in runner.status
    catalogue(runner, "run-a", "completed")
    assert follow(runner, client, entry).status == "completed"


def test_a_control_process_gone_before_the_send_was_taken_requeues_the_entry(runner: QueueRunner) -> None:
    client = FakeClient(seg=FakeSeg(boot_ns=BOOT + 1))  # a new control process: the old one's table is gone
    entry = follow(runner, client, _sent(runner, running=None))
    assert entry.status == "queued" and runner.store.state().stopped is None


def test_a_run_cut_by_a_restart_of_the_rig_is_kept_aborted_and_the_queue_goes_on(runner: QueueRunner) -> None:
    client = FakeClient(seg=FakeSeg(boot_ns=BOOT + 1))
    entry = _sent(runner)
    assert follow(runner, client, entry).status == "running"  # the restarted recorder has yet to close it
    catalogue(runner, "run-a", "aborted")
    entry = follow(runner, client, entry)
    assert entry.status == "aborted" and "interrupted by a restart" in str(entry.detail)
    assert runner.store.state().stopped is None  # this server never saw it run: a whole restart
    assert [e.repeat_index for e in runner.store.entries(("queued",))] == [1]  # not re-queued


def test_an_interrupted_entry_is_queued_again_when_its_campaign_asks(runner: QueueRunner) -> None:
    client = FakeClient(seg=FakeSeg(boot_ns=BOOT + 1))
    entry = _sent(runner, requeue=True)
    catalogue(runner, "run-a", "aborted")
    follow(runner, client, entry)
    queued = runner.store.entries(("queued",))
    assert [(e.item_index, e.repeat_index) for e in queued] == [(0, 0), (0, 1)]  # again, first


def test_a_control_process_that_died_under_this_server_stops_the_queue(runner: QueueRunner) -> None:
    client = FakeClient()
    client.st.update(plan_run=3, plan_active=1)
    client.row(3, "run-a", "running")
    entry = follow(runner, client, _sent(runner))  # seen running here
    gone = FakeClient(seg=FakeSeg(boot_ns=BOOT + 1))
    catalogue(runner, "run-a", "aborted")
    assert follow(runner, gone, entry).status == "aborted"
    assert runner.store.state().stopped == "c item 0: the control process died during it"


def test_a_run_that_completed_before_the_restart_completes_its_entry(runner: QueueRunner) -> None:
    client = FakeClient(seg=FakeSeg(boot_ns=BOOT + 1))
    catalogue(runner, "run-a", "completed")
    assert follow(runner, client, _sent(runner)).status == "completed"


def test_a_run_no_recorder_saw_is_interrupted_after_the_wait(runner: QueueRunner,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    client = FakeClient(seg=FakeSeg(boot_ns=BOOT + 1))
    entry = _sent(runner)
    assert follow(runner, client, entry).status == "running"
    monkeypatch.setattr(queue_mod, "RECORDER_WAIT_S", 0.0)
    entry = follow(runner, client, entry)
    assert entry.status == "aborted" and "(no data recorded)" in str(entry.detail)


def test_the_loops_pace_is_its_speed_or_what_its_clock_shows() -> None:
    pace = LoopPace()
    assert pace.rate(2.0) == 2.0
    assert pace.rate(0.0) == 1.0  # at --speed max, before anything is measured
    for i in range(11):
        pace.observe(100.0 + 0.1 * i, 50.0 + 2.5 * i)  # 25 loop seconds per wall second
    assert pace.rate(0.0) == pytest.approx(25.0)
    pace.observe(101.1, 0.01)  # a new control process: its clock starts again
    assert pace.rate(0.0) == 1.0
    for i in range(11):
        pace.observe(200.0 + 0.1 * i, 10.0 * i, boot_ns=7)
    pace.observe(201.1, 500.0, boot_ns=8)  # another one, whose clock is already past the last: told by its boot
    assert pace.rate(0.0) == 1.0


def test_the_eta_is_the_loop_time_left_at_the_loops_pace(runner: QueueRunner,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    """Two queued 2 s steps with 1 s settles, the active one 0.5 s from its end, at 10× real time."""
    client = FakeClient()
    client.st.update(plan_run=3, plan_active=1, plan_duration_s=2.0, plan_t_s=1.5, speed=0.0)
    monkeypatch.setattr(runner.services.link, "peek", lambda: client)
    item = {"plan": {"kind": "step", "duration_s": 2.0}, "controller": "pi-mbpi", "repeat": 3, "settle_s": 1.0}
    _, entries = runner.store.add(parse_campaign({"name": "c", "items": [item]}), "tester")
    runner.store.mark_starting(entries[0].entry_id, "run-a", BOOT)
    runner.store.mark_running(entries[0].entry_id, 3)
    for i in range(11):
        runner._pace.observe(0.1 * i, 1.0 * i)
    assert runner.public()["eta_s"] == pytest.approx((0.5 + 2 * (2.0 + 1.0)) / 10.0)


def test_a_command_the_loop_did_not_answer_in_time_is_asked_again_not_a_stop(
    runner: QueueRunner, monkeypatch: pytest.MonkeyPatch
) -> None:
    """No answer within the client's timeout (a loop busy a moment) is no refusal: the queue waits
    and asks again; it stopped the whole campaign on it once."""
    import backend.queue
    from backend.refusals import UnavailableError

    item = {"plan": {"kind": "step", "duration_s": 2.0}, "controller": "pi-mbpi"}
    _, entries = runner.store.add(parse_campaign({"name": "c", "items": [item]}), "tester")
    client = FakeClient()
    client.st.update(controller=0.0, plan_active=0.0)
    client.presets = ["off", "pi-mbpi"]  # type: ignore[attr-defined]  # the loop runs "off": a switch is due
    client.controller_command = lambda name: Command(Cmd.CONTROLLER, (1.0,))  # type: ignore[attr-defined]
    client.setpoint_command = lambda angle: Command(Cmd.SETPOINT, (angle,))  # type: ignore[attr-defined]

    async def unanswered(*args: object, **kwargs: object) -> None:
        raise UnavailableError("command 4: no answer from the control loop within 2.0 s")

    monkeypatch.setattr(backend.queue, "audited", unanswered)
    runner.services.calibration = type("Idle", (), {"running": staticmethod(lambda: False)})()  # type: ignore[assignment]
    asyncio.run(runner._start(client, entries[0], runner.store.state()))  # type: ignore[arg-type]
    assert runner.store.state().stopped is None
    assert runner.status.startswith("waiting: the loop did not answer before c item 0 (command 4: no answer")
    assert runner.store.get(entries[0].entry_id).status == "queued"  # type: ignore[union-attr]


def test_a_run_the_control_processs_stop_cuts_is_no_abort_that_stops_the_queue(runner: QueueRunner) -> None:
    """The whole rig killed: its control process ends the running plan as aborted while it stops,
    and a server that outlives it a moment once took that for an operator's abort and latched the
    queue stopped, so the restarted rig ran nothing more. Stopping, the run is left to whoever
    follows next (which finds it interrupted)."""
    client = FakeClient()
    client.st.update(plan_run=3, plan_active=0)
    client.row(3, "run-a", "aborted")
    client.seg.stopping = True
    entry = follow(runner, client, _sent(runner))
    assert entry.status == "running" and runner.store.state().stopped is None
    assert runner.status.startswith("waiting: the control process running c item 0 is stopping")
    client.seg.stopping = False  # the same row without a stop: an abort, and the queue stops
    assert follow(runner, client, entry).status == "aborted" and runner.store.state().stopped is not None
