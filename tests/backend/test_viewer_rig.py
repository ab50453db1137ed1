"""The 3D view of a rig of several joints: each joint drawn from its own plant beside the first, live
from the segment's ring and replayed from a rig run's file."""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Iterator

import numpy as np
import pytest
import viser

from app.channels import CH, N_CHANNELS
from app.experiments.runfile import RunMeta, write_run
from app.rigs.store import load_rig
from app.rt import shm
from backend.viewer import SegmentSource
from backend.viewer._estop import EstopResult
from backend.viewer._replay import RecordedRun
from backend.viewer._view import JOINT_SPACING_M, TestbedView

PAIR = load_rig("testbed-pair", None)


@pytest.fixture
def pair_segment() -> Iterator[str]:
    """A segment of the pair as its loop publishes it: each joint's plant, a row of both joints."""
    name = f"softarm-vrig-{uuid.uuid4().hex[:8]}"
    w = shm.SegmentWriter(name, {"presets": ["off"], "laws": {"0": "off"}, "faults": {}, "driver": "sim"},
                          joints=("first", "second"))  # fmt: skip
    docs = [{"joint": j.name, "driver": "sim", "params": j.plant.model_dump(), "load_kg": 0.0} for j in PAIR.joints]
    w.write_doc(shm.DOC_PLANT, json.dumps({**docs[0], "joints": docs}).encode())
    row = np.zeros(2 * N_CHANNELS)
    row[CH["angle_rad"]] = 0.1
    row[N_CHANNELS + CH["angle_rad"]] = -0.3
    w.publish(row)
    w.beat(time.monotonic_ns())
    yield name
    w.close()


@pytest.fixture
def server() -> Iterator[viser.ViserServer]:
    s = viser.ViserServer(port=0, verbose=False)
    yield s
    s.stop()


def test_the_live_view_draws_each_joint_of_the_rig_from_its_own_plant(pair_segment: str, server) -> None:
    source = SegmentSource(pair_segment)
    snap = source.poll()
    source.close()
    assert snap.status == "live" and snap.name == "first" and [o.name for o in snap.others] == ["second"]
    second = snap.others[0]
    assert second.sample is not None and second.sample["angle_rad"] == -0.3 and snap.sample["angle_rad"] == 0.1
    assert second.geometry.r_m == PAIR.joints[1].plant.r and snap.geometry.r_m == PAIR.joints[0].plant.r
    view = TestbedView(server, lambda: EstopResult(True, "direct", ""))
    view.update(snap)
    wheel = server.scene.get_handle_by_name("/rig/second/wheel")
    assert wheel is not None and wheel.radius == pytest.approx(0.022)  # type: ignore[attr-defined]
    assert server.scene.get_handle_by_name("/rig/second").position[1] == pytest.approx(JOINT_SPACING_M)  # type: ignore[union-attr]
    assert view.extra[0].name_label.text == "second" and view.main.name_label.text == "first"
    view.update(snap)  # the same rig again: nothing rebuilt
    assert view.extra[0].root == "/rig/second" and len(view.extra) == 1


def test_a_replayed_rig_run_draws_every_joint(tmp_path, server) -> None:
    n = 100
    t = np.arange(n) / 2000.0
    chans = {name: np.zeros(n) for name in CH}
    chans["t_s"] = t
    first = dict(chans)
    second = {**chans, "angle_rad": np.linspace(0.0, -0.5, n)}
    meta = RunMeta(run_id="20261225T000000Z-00000001", plan={}, plan_kind="free", controller="off", gains={},
                   plant=PAIR.joints[1].plant.model_dump(), model={}, started_utc="2026-12-25T00:00:00Z",
                   duration_s=n / 2000.0, status="completed", metrics={}, sample_rate_hz=2000.0,
                   rig=PAIR.document(), joint="second")  # fmt: skip
    path = tmp_path / "run.h5"
    write_run(path, meta, second, {"first": first})
    run = RecordedRun.from_file(path)
    snap = run.snapshot(run.duration_s, 1.0, False, {})
    assert snap.name == "second" and snap.sample is not None and snap.sample["angle_rad"] == pytest.approx(-0.5)
    assert [o.name for o in snap.others] == ["first"] and snap.others[0].geometry.r_m == PAIR.joints[0].plant.r
    view = TestbedView(server, lambda: EstopResult(True, "direct", ""))
    view.update(snap)
    assert server.scene.get_handle_by_name("/rig/first/wheel") is not None
