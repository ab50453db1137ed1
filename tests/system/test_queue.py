"""The experiment queue with real processes: campaigns run in order under the lease, a trip stops
the queue until an operator resumes it, and a campaign survives kill -9 of the API server and of
the whole `softarm serve` with every item's run recorded exactly once."""

from __future__ import annotations

import json
import os
import signal
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from app import cli
from app.experiments.catalog import Catalog
from app.rt import shm
from app.settings import Settings
from backend.main import create_app
from tests.system.procs import (
    ServedApp,
    child_pid,
    free_port,
    start_control,
    start_emulator,
    start_recorder,
    start_serve,
    stop,
    wait_attached,
    wait_for,
)

pytestmark = pytest.mark.system
TOKEN = "queue-test-token-0123"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def _items(*plans: dict[str, Any], controller: str = "pi-mbpi", **extra: Any) -> list[dict[str, Any]]:
    return [{"plan": p, "controller": controller, "settle_s": 0.1} | extra for p in plans]


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    """A control process (10× real time) and its recorder, the API server in this process (its
    queue runner running), on real shared memory and sockets; shared by the tests of this module."""
    name = f"queue-{uuid.uuid4().hex[:6]}"
    data = tmp_path_factory.mktemp("queue") / "data"
    control = start_control(name, "--speed", "10")
    recorder = start_recorder(name, data)
    try:
        wait_attached(recorder, name)
        with ServedApp(create_app(Settings(segment=name, token=TOKEN, data_dir=data, lease_s=30.0))) as api:
            yield api.url, data
    finally:
        stop(recorder)
        stop(control)
        shm.segment_path(name).unlink(missing_ok=True)


@pytest.fixture
def served(stack: tuple[str, Path]) -> tuple[str, Path]:
    """The module's stack with its queue as a new one: the loop reset, nothing queued, running."""
    url, _ = stack
    h = _lease(url, "fresh")
    httpx.post(f"{url}/api/reset", headers=h)
    httpx.post(f"{url}/api/queue/clear", headers=h)
    if _queue(url)["active"] is not None:
        httpx.post(f"{url}/api/queue/abort", headers=h)
        wait_for(lambda: _queue(url)["active"] is None, timeout_s=30)
    httpx.post(f"{url}/api/reset", headers=h)
    assert httpx.post(f"{url}/api/queue/resume", headers=h).status_code == 200
    httpx.delete(f"{url}/api/lease", headers=h)
    return stack


def _lease(url: str, holder: str) -> dict[str, str]:
    r = httpx.post(f"{url}/api/lease", headers=AUTH, json={"holder": holder, "force": True})
    assert r.status_code == 200, r.text
    return {**AUTH, "X-Lease": r.json()["lease_id"]}


def _queue(url: str) -> dict[str, Any]:
    return httpx.get(f"{url}/api/queue", headers=AUTH).json()


def _history(url: str, campaign_id: str) -> list[dict[str, Any]]:
    return httpx.get(f"{url}/api/queue/history", headers=AUTH, params={"campaign": campaign_id}).json()


def test_a_campaign_runs_in_order_under_the_lease_and_its_runs_name_it(
    served: tuple[str, Path], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    url, data = served
    other = _lease(url, "an operator")  # someone holds the lease: the queue waits for it
    # Each step from rest: settled 0.5 s (5 s of the loop's time at 10×) at 0 rad before it.
    campaign = {"name": "basics", "items": _items({"kind": "step", "duration_s": 2.0}, repeat=2, settle_s=0.5)
                + _items({"kind": "sine", "duration_s": 1.0}, controller="pid-zn")}  # fmt: skip
    alice = _lease(url, "alice")  # alice queues it: it may run under her lease, or a free one
    r = httpx.post(f"{url}/api/queue", headers=alice, json=campaign)
    assert r.status_code == 201, r.text
    cid = r.json()["campaign_id"]
    assert [(e["item"], e["repeat"], e["status"]) for e in r.json()["entries"]] == [(0, 0, "queued"), (0, 1, "queued"),
                                                                                  (1, 0, "queued")]  # fmt: skip
    _lease(url, "bob")  # bob takes it over: the queue must not start under his lease
    wait_for(lambda: "waiting for the lease (bob holds it)" in _queue(url)["status"], timeout_s=10)
    assert _queue(url)["active"] is None
    httpx.delete(f"{url}/api/lease", headers=_lease(url, "bob"))  # free: the queue takes it as "queue"
    done = wait_for(lambda: len(h := _history(url, cid)) == 3 and h, timeout_s=60)
    assert [e["status"] for e in done] == ["completed"] * 3
    by_start = sorted(done, key=lambda e: e["started_utc"])
    assert [(e["item"], e["repeat"]) for e in by_start] == [(0, 0), (0, 1), (1, 0)]  # in queue order
    catalog = Catalog(data)
    runs = wait_for(lambda: len(rs := catalog.list(campaign_id=cid)) == 3 and all(r.status == "completed"
                                                                                  for r in rs) and rs)  # fmt: skip
    assert {r.run_id for r in runs} == {e["run_id"] for e in done}  # each entry's run, once
    assert sorted((r.meta.campaign_item, r.controller) for r in runs) == [(0, "pi-mbpi"), (0, "pi-mbpi"),
                                                                         (1, "pid-zn")]  # fmt: skip
    listed = httpx.get(f"{url}/api/runs", headers=AUTH, params={"campaign": cid}).json()
    assert {r["run_id"] for r in listed} == {r.run_id for r in runs} and all(r["campaign_id"] == cid for r in listed)
    summary = httpx.get(f"{url}/api/queue/campaigns/{cid}", headers=AUTH).json()
    step = summary["items"][0]["metrics"]["rise_time_s"]
    assert step["n"] == 2 and step["std"] is not None and step["min"] <= step["mean"] <= step["max"]
    assert summary["entries"] == {"completed": 3}
    audit = httpx.get(f"{url}/api/audit", headers=AUTH, params={"limit": 200}).json()
    assert sum(1 for a in audit if a["action"] == "queue.experiment" and a["outcome"] == "applied"
               and a["request"]["campaign"]["id"] == cid) == 3  # fmt: skip
    del other
    # The campaign's report, from the data directory alone.
    monkeypatch.setenv("SOFTARM_DATA_DIR", str(data))
    assert cli.main(["report", "--campaign", cid]) == 0
    out = data / "report" / f"campaign-{cid}"
    text = (out / "report.md").read_text()
    assert "| 0 | step | pi-mbpi | 2/2 |" in text and "| 1 | sine | pid-zn | 1/1 |" in text
    assert f"{step['mean']:.3g}"[:4] in text  # the same mean as the API's summary
    assert (out / "overlay-step.png").read_bytes()[:4] == b"\x89PNG" and (out / "overlay-sine.png").is_file()
    capsys.readouterr()
    assert cli.main(["report", "--campaign", "C20990101T000000Z-00000000"]) == 2
    assert "no campaign" in capsys.readouterr().err
    assert cli.main(["report", "--campaign", "../x"]) == 2


def test_a_trip_during_an_item_stops_the_queue_until_an_operator_resumes_it(served: tuple[str, Path]) -> None:
    url, _ = served
    campaign = {"name": "trips", "items": _items(*({"kind": "sine", "duration_s": 30.0} for _ in range(2)))
                + _items({"kind": "step", "duration_s": 1.0})}  # fmt: skip
    ops = _lease(url, "ops")
    cid = httpx.post(f"{url}/api/queue", headers=ops, json=campaign).json()["campaign_id"]
    httpx.delete(f"{url}/api/lease", headers=ops)
    first = wait_for(lambda: (a := _queue(url)["active"]) is not None and a["status"] == "running" and a)
    assert httpx.post(f"{url}/api/estop", headers=AUTH).status_code == 200  # the trip, mid-item
    q = wait_for(lambda: (q := _queue(url))["stopped"] and q, timeout_s=10)
    assert "tripped: estop" in q["stopped"] and f"item {first['item']}" in q["stopped"]
    failed = _history(url, cid)
    assert [(e["entry_id"], e["status"]) for e in failed] == [(first["entry_id"], "failed")]
    ops = _lease(url, "ops")
    r = httpx.post(f"{url}/api/queue/resume", headers=ops)
    assert r.status_code == 409 and "reset" in r.json()["detail"]  # not while tripped
    assert httpx.post(f"{url}/api/reset", headers=ops).status_code == 200
    httpx.delete(f"{url}/api/lease", headers=ops)  # the lease free, the loop reset: only the latch holds it
    time.sleep(1.5)  # ten of the runner's polls
    q = _queue(url)
    assert q["stopped"] and len(q["queued"]) == 2 and q["active"] is None  # latched: nothing ran meanwhile
    ops = _lease(url, "ops")
    assert httpx.post(f"{url}/api/queue/resume", headers=ops).status_code == 200
    httpx.delete(f"{url}/api/lease", headers=ops)
    second = wait_for(lambda: (a := _queue(url)["active"]) is not None and a["status"] == "running" and a)
    assert second["item"] == 1
    ops = _lease(url, "ops")  # an abort: the run is kept, the queue stops again
    assert httpx.post(f"{url}/api/queue/abort", headers=ops).json()["stopped"] == "aborted by ops"
    wait_for(lambda: any(e["status"] == "aborted" for e in _history(url, cid)), timeout_s=10)
    assert httpx.post(f"{url}/api/queue/abort", headers=ops).status_code == 409  # nothing runs
    assert httpx.post(f"{url}/api/queue/clear", headers=ops).json()["queued"] == []


@pytest.mark.serial  # the loop at its real-time settings, as on a lab's rig: the machine to itself
def test_a_fault_of_the_rig_during_an_item_stops_the_queue_with_its_cause(tmp_path: Path) -> None:
    """The testbed behind its UDP protocol (the emulator), from a cold start with the link's defaults:
    the campaign's first item starts with no reset; the encoder freezes (SIGUSR1) while it runs: the
    loop trips in the item's motion on the frozen encoder, the item fails with it, the next stays queued."""
    emulator, addr = start_emulator(tmp_path)
    name, data = f"qrig-{uuid.uuid4().hex[:6]}", tmp_path / "data"
    control = start_control(name, "--driver", "testbed", "--testbed-addr", addr, rt=True)
    recorder = start_recorder(name, data)
    try:
        wait_attached(recorder, name)
        with ServedApp(create_app(Settings(segment=name, token=TOKEN, data_dir=data, lease_s=30.0))) as api:
            url = api.url
            step = {"kind": "step", "duration_s": 1.0}
            sine = {"kind": "sine", "duration_s": 40.0, "amplitude_rad": 0.3, "omega_rad_s": 3.0}
            ops = _lease(url, "ops")
            cid = httpx.post(f"{url}/api/queue", headers=ops, json={"name": "rig", "items": _items(step, sine, sine)}
                             ).json()["campaign_id"]  # fmt: skip
            httpx.delete(f"{url}/api/lease", headers=ops)
            # the first item runs from the cold start to its end: no trip, no reset
            done = wait_for(lambda: (h := _history(url, cid)) and h, timeout_s=30)
            assert [e["status"] for e in done] == ["completed"], (done, _queue(url)["stopped"])
            second = wait_for(lambda: (a := _queue(url)["active"]) is not None and a["status"] == "running" and a,
                              timeout_s=30)  # fmt: skip
            emulator.send_signal(signal.SIGUSR1)  # the encoder freezes in the item's motion
            q = wait_for(lambda: (q := _queue(url))["stopped"] and q, timeout_s=30)
            assert "tripped: frozen-encoder" in q["stopped"], q["stopped"]
            newest = _history(url, cid)[0]  # newest first
            assert (newest["entry_id"], newest["status"]) == (second["entry_id"], "failed")
            assert len(q["queued"]) == 1 and q["active"] is None
    finally:
        for proc in (recorder, control, emulator):
            stop(proc)
        shm.segment_path(name).unlink(missing_ok=True)


def test_the_cli_queues_lists_and_refuses_cleanly(served: tuple[str, Path], tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    url, _ = served
    monkeypatch.setenv("SOFTARM_TOKEN", TOKEN)
    good = tmp_path / "c.yaml"
    good.write_text("name: cli\nitems:\n  - {plan: {kind: step, duration_s: 0.5}, controller: pi-mbpi, repeat: 2,"
                    " settle_s: 0}\n")  # fmt: skip
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: cli\nitems:\n  - {plan: {kind: step}, controller: pi-mbpi, repeat: -1}\n")
    assert cli.main(["queue", "add", str(bad), "--url", url]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "items.0.repeat" in err
    assert _queue(url)["queued"] == [] and _queue(url)["active"] is None  # nothing queued
    assert cli.main(["queue", "pause", "--url", url]) == 0  # queued while paused: it waits
    capsys.readouterr()
    assert cli.main(["queue", "add", str(good), "--url", url, "--json"]) == 0
    added = json.loads(capsys.readouterr().out)
    assert len(added["entries"]) == 2
    assert cli.main(["queue", "ls", "--url", url, "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert listed["paused"] and len(listed["queued"]) == 2
    assert listed["eta_s"] == pytest.approx(0.1)  # 1 s of plans in the loop's time, at 10× real time
    assert cli.main(["queue", "remove", "999999", "--url", url]) == 2
    assert "no entry 999999" in capsys.readouterr().err
    assert cli.main(["queue", "move", str(added["entries"][1]["entry_id"]), "0", "--url", url]) == 0
    assert cli.main(["queue", "resume", "--url", url]) == 0
    capsys.readouterr()
    wait_for(lambda: len(_history(url, added["campaign_id"])) == 2, timeout_s=30)
    assert cli.main(["queue", "show", added["campaign_id"], "--url", url]) == 0
    assert "item 0: step with pi-mbpi, 2/2 completed" in capsys.readouterr().out
    assert cli.main(["queue", "history", "--url", url, "--limit", "0"]) == 2


def test_check_runs_what_the_server_runs_and_queues_nothing(served: tuple[str, Path], tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch,
                                                            capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    """`queue add --check` is the server's check (this rig's limits, the gate on its model), not a
    looser one of its own; with no server it runs the same gate offline and says so."""
    url, _ = served
    monkeypatch.setenv("SOFTARM_TOKEN", TOKEN)
    cases = {
        "far": ("  - {plan: {kind: step}, controller: pi-mbpi, rest_rad: 3.0}", "items.0.rest_rad: within ±"),
        "unstable": ("  - {plan: {kind: step}, controller: pi-mbpi, gains: {Kp_pos: 200}}",
                     "items.0.gains: pi-mbpi unstable by the analysis; force to apply"),
        "unknown": ("  - {plan: {kind: step}, controller: pid, gains: {Kq: 1}}", "items.0.gains.Kq: not a gain of pid"),
        "yes": ("  - {plan: {kind: step}, controller: pid, gains: {Kp: yes}}", "items.0.gains.Kp"),
    }  # fmt: skip
    for name, (item, says) in cases.items():
        path = tmp_path / f"{name}.yaml"
        path.write_text(f"name: {name}\nitems:\n{item}\n")
        assert cli.main(["queue", "add", str(path), "--check", "--url", url]) == 2, name
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and says in err, (name, err)
    good = tmp_path / "good.yaml"
    good.write_text(
        "name: good\nitems:\n  - {plan: {kind: step}, controller: pi-mbpi, gains: {Kp_pos: 10}, repeat: 3}\n"
    )
    assert cli.main(["queue", "add", str(good), "--check", "--url", url]) == 0
    assert capsys.readouterr().out.endswith("1 items, 3 runs: valid, checked by the server\n")
    assert _queue(url)["queued"] == [] and _queue(url)["active"] is None  # nothing queued by any check
    monkeypatch.delenv("SOFTARM_TOKEN")  # no server to ask: the same gate, offline
    assert cli.main(["queue", "add", str(tmp_path / "unstable.yaml"), "--check", "--url", url]) == 2
    assert "items.0.gains: pi-mbpi unstable by the analysis" in capsys.readouterr().err
    assert cli.main(["queue", "add", str(good), "--check", "--url", url]) == 0
    assert "valid, checked offline, on the paper's model" in capsys.readouterr().out


@pytest.mark.slow
def test_a_campaign_survives_kill_9_of_the_api_server_and_of_the_whole_serve(tmp_path: Path) -> None:
    """20 items at 10× real time: kill -9 of the API server (the supervisor restarts it), then of the
    supervisor (every child goes; a new `softarm serve` starts): the campaign completes, each item's
    run recorded exactly once, the interrupted one as aborted with its data."""
    data, port, name = tmp_path / "data", free_port(), f"qkill-{uuid.uuid4().hex[:6]}"
    url = f"http://127.0.0.1:{port}"
    os.environ["SOFTARM_TOKEN"] = TOKEN
    try:
        serve = start_serve(name, data, port, "--speed", "10")
        wait_for(lambda: _up(url), timeout_s=60)
        # 1.6 s of wall time a run at 10×: the first half of one is a window polls on a loaded machine catch
        campaign = {"name": "overnight", "items": _items(*({"kind": "step", "duration_s": 16.0} for _ in range(20)),
                                                          settle_s=0.0)}  # fmt: skip
        ops = _lease(url, "ops")
        cid = httpx.post(f"{url}/api/queue", headers=ops, json=campaign).json()["campaign_id"]
        httpx.delete(f"{url}/api/lease", headers=ops)
        wait_for(lambda: len(_history(url, cid)) >= 3, timeout_s=60)
        during_api = _running(url)  # early in a run
        os.kill(child_pid(data, "api"), signal.SIGKILL)  # the API server, mid-run
        wait_for(lambda: _up(url) and len(_history(url, cid)) >= 8, timeout_s=90)
        during_serve = _running(url)
        serve.send_signal(signal.SIGKILL)  # the whole serve: its children follow it down
        serve.wait(10)
        wait_for(lambda: not _up(url), timeout_s=30)
        serve = start_serve(name, data, port, "--speed", "10")
        done = wait_for(lambda: _up(url) and len(h := _history(url, cid)) == 20 and h, timeout_s=180)
    finally:
        del os.environ["SOFTARM_TOKEN"]
        if "serve" in locals():
            stop(serve)
    by_entry = {e["entry_id"]: e for e in done}
    assert by_entry[during_api]["status"] == "completed"  # the loop ran it on; the new server followed it
    interrupted = [e for e in done if e["status"] != "completed"]
    assert [e["entry_id"] for e in interrupted] == [during_serve], interrupted  # only the one the rig's kill cut
    assert interrupted[0]["status"] == "aborted" and "interrupted" in interrupted[0]["detail"]
    assert sorted(e["item"] for e in done) == list(range(20))  # every item once (none re-queued: not asked)
    catalog = Catalog(data)
    runs = catalog.list(campaign_id=cid)
    assert sorted(r.run_id for r in runs) == sorted(e["run_id"] for e in done)  # each once, none missing or extra
    for r in runs:
        entry = next(e for e in done if e["run_id"] == r.run_id)
        assert r.status == entry["status"] and r.meta.campaign_item == entry["item"]
        assert r.path.is_file()  # its data kept, the interrupted one's too


def _running(url: str) -> int:
    """The entry id of the run in progress, caught in the first half of it."""

    def early() -> int | None:
        # One request per poll while looking (the run's progress); the entry once one is caught: two
        # requests a poll missed the 0.4 s window of a run on a loaded machine, every poll of a run.
        st = httpx.get(f"{url}/api/experiments/current", headers=AUTH).json()
        if not (st["active"] and st["progress"] < 0.5):
            return None
        a = _queue(url)["active"]
        return int(a["entry_id"]) if a is not None and a["run_id"] == st["run_id"] else None

    try:
        return wait_for(early, timeout_s=30, poll_s=0.01)
    except AssertionError:
        raise AssertionError(f"no run caught early in 30 s; the queue: {_queue(url)}") from None


def _up(url: str) -> bool:
    try:
        return httpx.get(f"{url}/api/health", headers=AUTH, timeout=2.0).json().get("control_alive") is True
    except (httpx.HTTPError, ValueError):
        return False


def _audit(url: str, limit: int = 30) -> list[dict[str, Any]]:
    return httpx.get(f"{url}/api/audit", headers=AUTH, params={"limit": limit}).json()


def test_an_operator_can_always_pause_and_abort_what_the_queue_runs(
    served: tuple[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """While a campaign runs under the queue's own lease, the CLI pauses it without taking a lease;
    another operator's lease refuses the changes (one line naming them and --force) but never a
    pause or an abort; --force takes the lease; the audit log names who did each."""
    url, _ = served
    monkeypatch.setenv("SOFTARM_TOKEN", TOKEN)
    f = tmp_path / "long.yaml"
    f.write_text("name: long\nitems:\n  - {plan: {kind: sine, duration_s: 60}, controller: pi-mbpi, repeat: 3,"
                 " settle_s: 0.1}\n")  # fmt: skip
    capsys.readouterr()
    assert cli.main(["queue", "add", str(f), "--url", url, "--json"]) == 0
    cid = json.loads(capsys.readouterr().out)["campaign_id"]
    first = wait_for(lambda: (a := _queue(url)["active"]) is not None and a["status"] == "running" and a)
    assert httpx.get(f"{url}/api/lease", headers=AUTH).json()["holder"] == "queue"
    assert cli.main(["queue", "pause", "--url", url]) == 0  # the queue's own lease is nobody's
    assert _queue(url)["paused"]
    for argv in (["queue", "move", "999", "0"], ["queue", "remove", "999"]):
        assert cli.main([*argv, "--url", url]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "no entry 999" in err, err
    alice = _lease(url, "alice")  # another operator takes the lease
    assert cli.main(["queue", "clear", "--url", url]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "held by 'alice'" in err and "--force" in err and "lease: lease" not in err, err
    assert len(_queue(url)["queued"]) == 2  # nothing changed
    assert cli.main(["queue", "abort", "--url", url]) == 0  # never refused
    capsys.readouterr()
    done = wait_for(lambda: (h := _history(url, cid)) and h, timeout_s=30)
    assert [(e["entry_id"], e["status"]) for e in done] == [(first["entry_id"], "aborted")]
    assert _queue(url)["stopped"].startswith("aborted by softarm queue abort (")
    assert httpx.get(f"{url}/api/lease", headers=AUTH).json()["holder"] == "alice"  # hers still
    assert cli.main(["queue", "clear", "--url", url, "--force"]) == 0
    assert _queue(url)["queued"] == []
    entries = _audit(url)
    acts = {(e["action"], e["who"].split(" (")[0]) for e in entries}
    wanted = {("queue.pause", "softarm queue pause"), ("queue.abort", "softarm queue abort"),
              ("lease.takeover", "softarm queue clear"), ("queue.clear", "softarm queue clear")}  # fmt: skip
    assert wanted <= acts, acts
    takeover = next(e for e in entries if e["action"] == "lease.takeover")
    assert takeover["request"] == {"from": "alice"}
    httpx.delete(f"{url}/api/lease", headers=alice)  # no longer hers: refused, nothing changes
    assert httpx.get(f"{url}/api/lease", headers=AUTH).json()["held"] is False  # the CLI gave it back


def test_status_estop_and_reset_from_the_cli(served: tuple[str, Path], monkeypatch: pytest.MonkeyPatch,
                                             capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    """The operator's buttons without a browser: the e-stop trips (the trip says what and who is in
    the audit), a refusal while tripped names the trip and how to reset, status shows it, reset
    clears it (leased: another's lease refuses it, --force takes it)."""
    url, _ = served
    monkeypatch.setenv("SOFTARM_TOKEN", TOKEN)
    capsys.readouterr()
    assert cli.main(["status", "--url", url]) == 0
    out = capsys.readouterr().out
    assert "control  up" in out and "trip     none" in out and "lease    free" in out, out
    assert cli.main(["estop", "--url", url]) == 0
    assert "trip: estop at t = " in capsys.readouterr().out
    state = httpx.get(f"{url}/api/state", headers=AUTH).json()
    assert state["trip"]["cause"] == "estop" and "emergency stop" in state["trip"]["detail"]
    ops = _lease(url, "ops")
    r = httpx.put(f"{url}/api/setpoint", headers=ops, json={"angle_rad": 0.1})
    assert r.status_code == 409
    assert "tripped (estop at " in r.json()["detail"] and "softarm reset" in r.json()["detail"], r.json()
    assert cli.main(["status", "--url", url, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["state"]["trip"]["cause"] == "estop"
    assert cli.main(["reset", "--url", url]) == 2  # ops holds the lease
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "held by 'ops'" in err and "--force" in err, err
    assert httpx.get(f"{url}/api/state", headers=AUTH).json()["trip"] is not None  # nothing changed
    assert cli.main(["reset", "--url", url, "--force"]) == 0
    assert "cleared estop at t = " in capsys.readouterr().out
    assert httpx.get(f"{url}/api/state", headers=AUTH).json()["trip"] is None
    entries = _audit(url)
    who: dict[str, str] = {}
    for e in entries:  # newest first: each action's latest
        who.setdefault(e["action"], e["who"])
    assert who["estop"].startswith("softarm estop (") and who["reset"].startswith("softarm reset (")
    trip = next(e for e in entries if e["action"] == "trip")
    assert trip["who"] == "control loop" and trip["detail"].startswith("estop at ")
