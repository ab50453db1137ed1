"""The viewer's segment following and its server, in-process: a SegmentWriter stands in for the loop."""

from __future__ import annotations

import json
import socket
import threading
import time
import uuid
from collections.abc import Iterator

import httpx
import numpy as np
import pytest

from app.channels import CH, N_CHANNELS
from app.rt import shm
from backend.viewer import PortBusyError, SegmentSource, run_viewer
from drivers.sim.params import PlantParams

EXTRA = {"presets": ["off", "pid-zn"], "laws": {"0": "off", "1": "pid"}, "faults": {"4": "estop"}, "driver": "sim"}


@pytest.fixture
def name() -> Iterator[str]:
    n = f"softarm-vproc-{uuid.uuid4().hex[:8]}"
    yield n
    shm.segment_path(n).unlink(missing_ok=True)


def writer_with_a_sample(name: str, angle_rad: float = 0.25, r_m: float = 0.019) -> shm.SegmentWriter:
    w = shm.SegmentWriter(name, EXTRA)
    params = PlantParams(r=r_m).model_dump()
    w.write_doc(shm.DOC_PLANT, json.dumps({"driver": "sim", "params": params, "load_kg": 0.0}).encode())
    row = np.zeros(N_CHANNELS)
    row[CH["angle_rad"]] = angle_rad
    w.publish(row)
    w.beat(time.monotonic_ns())
    return w


def test_the_source_follows_a_writer_going_and_coming_back(name: str) -> None:
    src = SegmentSource(name, retry_s=0.0)
    try:
        snap = src.poll()
        assert snap.status == "down" and "segment missing" in snap.message
        w = writer_with_a_sample(name)
        snap = src.poll()
        assert snap.status == "live" and snap.generation == 1
        assert snap.sample is not None and snap.sample["angle_rad"] == 0.25
        assert snap.state is not None and snap.info["presets"] == ["off", "pid-zn"]
        w.header[shm.HeaderWord.HEARTBEAT_NS] = time.monotonic_ns() - 2_000_000_000  # a writer that stopped beating
        snap = src.poll()
        assert snap.status == "down" and "not beating" in snap.message
        w.close(unlink=False)  # gone, its file left behind (as after a kill)
        shm.segment_path(name).unlink()
        w2 = writer_with_a_sample(name, angle_rad=-0.5, r_m=0.02)  # a new control process, other geometry
        snap = src.poll()  # notices the replacement
        assert snap.status == "down"
        snap = src.poll()  # reattaches
        assert snap.status == "live" and snap.generation == 2
        assert snap.sample is not None and snap.sample["angle_rad"] == -0.5
        assert snap.geometry.r_m == 0.02  # from the new segment's plant document
        w2.close()
    finally:
        src.close()


def test_the_viewer_serves_its_page_and_stops_without_a_control_process(name: str) -> None:
    stop = threading.Event()
    ports: list[int] = []
    errors: list[BaseException] = []

    def run() -> None:
        try:
            run_viewer(name, "127.0.0.1", 0, rate_hz=30.0, stop=stop, on_ready=ports.append)
        except BaseException as exc:
            errors.append(exc)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    try:
        deadline = time.monotonic() + 20.0
        while not ports and not errors and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ports and not errors, errors
        r = httpx.get(f"http://127.0.0.1:{ports[0]}/", trust_env=False, timeout=5.0)
        assert r.status_code == 200 and b"<html" in r.content.lower()
    finally:
        stop.set()
        t.join(15.0)
    assert not t.is_alive() and not errors


def test_a_busy_port_is_an_error_not_a_silent_move() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(PortBusyError, match=str(port)):
            run_viewer("softarm-none", "127.0.0.1", port)


def test_rate_out_of_range_is_refused() -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        run_viewer("softarm-none", rate_hz=500.0)
