"""A live control process for the API tests, and the API over it in-process (TestClient)."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.rt import shm
from app.settings import Settings
from backend.main import create_app
from tests.system.procs import start_control, stop

TOKEN = "test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture(scope="module")
def segment() -> Iterator[str]:
    name = f"softarm-api-{uuid.uuid4().hex[:8]}"
    proc = start_control(name)
    yield name
    stop(proc)
    shm.segment_path(name).unlink(missing_ok=True)


@pytest.fixture
def data_dir(tmp_path: Path) -> Path:
    return tmp_path / "data"


@pytest.fixture
def api(segment: str, data_dir: Path) -> Iterator[TestClient]:
    settings = Settings(segment=segment, token=TOKEN, data_dir=data_dir, lease_s=30.0)
    with TestClient(create_app(settings)) as client:
        yield client
        # Leave the shared control process as the next test expects it: reset, controller off.
        lease = client.post("/api/lease", headers=AUTH, json={"holder": "cleanup", "force": True}).json()["lease_id"]
        h = {**AUTH, "X-Lease": lease}
        cur = client.get("/api/experiments/current", headers=AUTH).json()
        if cur["active"]:
            client.post(f"/api/experiments/{cur['run_id']}/abort", headers=h)
        client.post("/api/reset", headers=h)
        client.put("/api/plant", headers=h, json={"load_kg": 0.0, "T_C": 0.17})


def lease_headers(api: TestClient, holder: str = "tester") -> dict[str, str]:
    r = api.post("/api/lease", headers=AUTH, json={"holder": holder, "force": True})
    assert r.status_code == 200, r.text
    return {**AUTH, "X-Lease": r.json()["lease_id"]}
