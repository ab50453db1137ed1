"""What the loop tests share: a simulated control loop on its own segment, and its client."""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import pytest

from app.rt import shm
from app.rt.client import ControlClient
from app.rt.loop import ControlLoop
from drivers.sim.driver import SimHardware


@pytest.fixture
def rig() -> Iterator[tuple[ControlLoop, ControlClient]]:
    name = f"softarm-test-{uuid.uuid4().hex[:8]}"
    loop = ControlLoop(SimHardware(seed=1), name=name, speed=0.0)
    loop.open()
    client = ControlClient(name)
    yield loop, client
    client.close()
    loop.close()
    shm.segment_path(name).unlink(missing_ok=True)
