"""Replays in the 3D view: the transport, a run file's frames, the API routes, and the viewer's
follower against a real API server (uvicorn, a live control process, real sockets)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.experiments.catalog import Catalog
from app.experiments.plans import LoadPlan, StepPlan
from app.experiments.service import run_experiment
from app.settings import Settings
from backend.main import create_app
from backend.replay import Replay, ReplayRequest
from backend.viewer._replay import RecordedRun, ReplayFollower
from drivers.sim.params import PlantParams
from tests.backend.conftest import AUTH, TOKEN
from tests.system.procs import ServedApp, wait_for


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_the_transport_plays_at_its_speed_holds_when_paused_and_stops_at_the_end() -> None:
    clock = FakeClock()
    replay = Replay(clock)
    assert not replay.state().active
    s = replay.set(ReplayRequest(run_id="r1", t_s=1.0, speed=2.0), duration_s=5.0)
    assert (s.active, s.run_id, s.t_s, s.playing, s.duration_s) == (True, "r1", 1.0, True, 5.0)
    clock.now += 1.5
    assert replay.state().t_s == pytest.approx(4.0)  # 1 s + 2 × 1.5 s
    clock.now += 10.0
    end = replay.state()
    assert (end.t_s, end.playing) == (5.0, False)  # held at the run's end, no longer playing
    paused = replay.set(ReplayRequest(run_id="r1", t_s=2.5, playing=False), duration_s=5.0)
    clock.now += 3.0
    assert (replay.state().t_s, replay.state().playing) == (2.5, False)
    assert replay.set(ReplayRequest(run_id="r1", t_s=99.0), duration_s=5.0).t_s == 5.0  # a seek past the end
    assert paused.version < replay.state().version
    assert replay.stop() and not replay.stop()
    assert not replay.state().active


def test_a_load_runs_frames_follow_its_samples_its_load_and_its_plant(tmp_path: Path) -> None:
    plant = PlantParams(r=0.021)
    out = run_experiment(LoadPlan(duration_s=1.0, attach_at_s=0.4, mass_kg=1.5), "pi-mbpi", plant=plant,
                         data_dir=tmp_path)  # fmt: skip
    entry = Catalog(tmp_path).get(out.run_id)
    assert entry is not None
    run = RecordedRun.from_file(entry.path)
    assert run.t_s[0] == 0.0 and run.duration_s == pytest.approx(1.0, abs=1e-3)
    assert run.geometry.r_m == pytest.approx(0.021)  # the run's own plant, not the default
    for t in (0.0, 0.25, 0.7, 0.9995, 5.0):
        snap = run.snapshot(t, 1.0, True, {})
        i = run.index_at(t)
        assert snap.status == "replay" and snap.recorded == (out.run_id, "pi-mbpi")
        assert snap.sample is not None and snap.state is not None
        assert snap.sample["angle_rad"] == run.channels["angle_rad"][i]
        assert run.t_s[i] <= max(t, 0.0) or i == 0
        assert snap.state["load_kg"] == (1.5 if t >= 0.4 else 0.0)
    assert run.index_at(0.25) == round(0.25 * 2000)  # 2 kHz samples
    assert math.isnan(run.fault_t_s)


@pytest.fixture
def step_run(data_dir: Path) -> str:
    return run_experiment(StepPlan(duration_s=1.0), "pi-mbpi", data_dir=data_dir).run_id


def test_the_transport_publishes_each_change_in_order_under_its_lock() -> None:
    seen: list[tuple[int, bool]] = []
    replay = Replay(on_change=lambda s: seen.append((s.version, s.active)))
    replay.set(ReplayRequest(run_id="r1"), duration_s=5.0)
    replay.set(ReplayRequest(run_id="r1", t_s=2.0), duration_s=5.0)
    assert replay.stop() and not replay.stop()
    assert seen == [(1, True), (2, True), (3, False)]  # a stop of nothing is no change


def test_the_routes_start_seek_and_stop_a_replay_and_announce_each_change(api: TestClient, step_run: str) -> None:
    assert api.get("/api/viewer/replay", headers=AUTH).json()["active"] is False
    assert api.put("/api/viewer/replay", json={"run_id": step_run}).status_code == 401
    r = api.put("/api/viewer/replay", headers=AUTH, json={"run_id": "no-such-run"})
    assert r.status_code == 404 and r.json()["detail"].startswith("run_id:")
    for bad in ({"run_id": step_run, "speed": 100}, {"run_id": step_run, "t_s": -1}, {"run_id": "../x"},
                {"run_id": step_run, "t_s": "1e400"}, {"run_id": step_run, "extra": 1}):  # fmt: skip
        r = api.put("/api/viewer/replay", headers=AUTH, json=bad)
        assert r.status_code == 422, (bad, r.text)
    assert api.get("/api/viewer/replay", headers=AUTH).json()["active"] is False  # the refusals changed nothing
    with api.websocket_connect("/ws/events", headers=AUTH) as ws:
        r = api.put("/api/viewer/replay", headers=AUTH, json={"run_id": step_run, "t_s": 0.5, "playing": False})
        assert r.status_code == 200, r.text
        s = r.json()
        assert (s["active"], s["run_id"], s["t_s"], s["playing"]) == (True, step_run, 0.5, False)
        assert s["duration_s"] == pytest.approx(1.0, abs=1e-3)
        event = ws.receive_json()
        assert event["type"] == "replay" and event["run_id"] == step_run and event["t_s"] == 0.5
        assert (event["version"] == s["version"] and event["seq"] != s["version"]) or event["seq"] > 0
        assert api.delete("/api/viewer/replay", headers=AUTH).json()["active"] is False
        assert ws.receive_json()["type"] == "replay"


@pytest.fixture
def server(segment: str, data_dir: Path) -> Iterator[ServedApp]:
    """The API server under uvicorn (its event watchers run), over the module's control process."""
    with ServedApp(create_app(Settings(segment=segment, token=TOKEN, data_dir=data_dir, lease_s=30.0))) as s:
        yield s


def test_the_viewer_follows_the_transport_and_a_trip_ends_the_replay(server: ServedApp, step_run: str) -> None:
    follower = ReplayFollower(server.url, TOKEN).start()
    try:
        assert follower.frame({}) is None  # live
        r = httpx.put(f"{server.url}/api/viewer/replay", headers=AUTH, json={"run_id": step_run, "t_s": 0.6,
                                                                             "playing": False})  # fmt: skip
        assert r.status_code == 200, r.text
        wait_for(lambda: follower.frame({}) is not None, timeout_s=10.0)
        snap = follower.frame({})
        assert snap is not None and snap.recorded is not None and snap.recorded[0] == step_run
        assert snap.sample is not None and snap.sample["t_s"] == pytest.approx(0.6, abs=1e-3)
        # A seek moves the drawn sample (only the seek is sent; the follower runs the clock).
        httpx.put(f"{server.url}/api/viewer/replay", headers=AUTH, json={"run_id": step_run, "t_s": 0.2,
                                                                         "playing": False})  # fmt: skip
        wait_for(lambda: (f := follower.frame({})) is not None and f.sample is not None
                 and abs(f.sample["t_s"] - 0.2) < 1e-3, timeout_s=10.0)  # fmt: skip
        # A trip ends it: every view shows the live joint in its fault.
        lease = httpx.post(f"{server.url}/api/lease", headers=AUTH, json={"holder": "t", "force": True}).json()
        assert httpx.post(f"{server.url}/api/estop", headers=AUTH).status_code == 200
        wait_for(lambda: follower.frame({}) is None, timeout_s=10.0)
        assert httpx.get(f"{server.url}/api/viewer/replay", headers=AUTH).json()["active"] is False
        httpx.post(f"{server.url}/api/reset", headers={**AUTH, "X-Lease": lease["lease_id"]})
    finally:
        follower.close()
    assert np.isfinite(snap.sample["angle_rad"])
