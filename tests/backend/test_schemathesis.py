"""Schemathesis over the whole OpenAPI: whatever the input, the server never answers 500.

The app is built at import (schemathesis loads its schema then, with the token: the schema is
not public); the control process it talks to starts in a module fixture, before any case runs.

Besides schemathesis' own positive and negative cases, a body hook puts the numbers JSON can
carry but floats cannot (`1e400`, `-1e400`, `NaN`, `Infinity`), huge finite ones (`1e300`) and
booleans where numbers were generated, as raw JSON text: the class of input that once made
the server answer 500 (an inf echoed into a 422 body, a LinAlgError in the analysis).
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from schemathesis.checks import not_a_server_error

from app.rt import shm
from app.settings import Settings
from backend.main import create_app
from tests.backend.conftest import AUTH, TOKEN
from tests.system.procs import start_control, stop

# Serial: its cases share one node id per test, which pytest-xdist's scheduler cannot tell apart.
pytestmark = [pytest.mark.system, pytest.mark.serial]

SEGMENT = f"softarm-fuzz-{uuid.uuid4().hex[:8]}"
DATA_DIR = Path(tempfile.mkdtemp(prefix="softarm-fuzz-"))
APP = create_app(Settings(segment=SEGMENT, token=TOKEN, data_dir=DATA_DIR, lease_s=3600.0))
schema = schemathesis.openapi.from_asgi("/openapi.json", APP, headers=AUTH)
# schemathesis' coverage phase (every boundary value of every field: ~4 000 requests, 70 % of this
# test's time) runs with `make fuzz`; `make test` runs its examples and 12 fuzzed cases per route.
schema.config.phases.update(
    phases=["examples", "fuzzing", *(["coverage"] if os.environ.get("SOFTARM_FUZZ_COVERAGE") else [])]
)
LEASE: dict[str, str] = {}
CLIENT: list[TestClient] = []

EXTREMES = ("1e400", "-1e400", "NaN", "Infinity", "-Infinity", "1e300", "-1e300", "1.7976931348623157e308",
            "5e-324", "true", "false", "null", '"1.5"', "[]", "{}")  # fmt: skip
"""JSON texts put where a number was: non-finite (as Python's parser reads them), huge, tiny, not numbers."""
_MARK = "__softarm_extreme__"


def _number_paths(value: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Where the numbers are in a JSON value (booleans are not numbers)."""
    if isinstance(value, bool):
        return []
    if isinstance(value, int | float):
        return [path]
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in _number_paths(v, (*path, k))]
    if isinstance(value, list):
        return [p for i, v in enumerate(value) for p in _number_paths(v, (*path, i))]
    return []


def with_extremes(body: Any, paths: set[tuple[Any, ...]], text: str) -> bytes:
    """The body as JSON text with `text` in place of the numbers at `paths`."""
    out = copy.deepcopy(body)
    for path in paths:
        if not path:
            return text.encode()
        node = out
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = _MARK
    return json.dumps(out).replace(json.dumps(_MARK), text).encode()


@schema.hook
def flatmap_body(context: Any, body: Any) -> st.SearchStrategy[Any]:
    """Most cases as generated; the rest with extreme numbers in place of some of the body's numbers."""
    paths = _number_paths(body)
    if not paths:
        return st.just(body)
    where = st.sets(st.sampled_from(paths), min_size=1)
    mutated = st.builds(with_extremes, st.just(body), where, st.sampled_from(EXTREMES))
    return st.one_of(st.just(body), mutated)


def test_the_extremes_are_put_where_the_numbers_were() -> None:
    body = {"mode": "pid", "gains": {"Kp": 0.4, "on": True}, "plan": {"steps": [[0.5, 0.4]]}}
    paths = set(_number_paths(body))
    assert paths == {("gains", "Kp"), ("plan", "steps", 0, 0), ("plan", "steps", 0, 1)}
    text = with_extremes(body, {("gains", "Kp"), ("plan", "steps", 0, 1)}, "1e400").decode()
    assert '"Kp": 1e400' in text and "[0.5, 1e400]" in text and '"on": true' in text
    assert json.loads(text)["gains"]["Kp"] == float("inf")  # what the server's parser makes of it


@pytest.fixture(scope="module", autouse=True)
def control_and_lease() -> Iterator[None]:
    proc = start_control(SEGMENT)
    with TestClient(APP) as client:  # runs the lifespan (telemetry hub, event watcher, queue runner)
        LEASE["id"] = client.post("/api/lease", headers=AUTH, json={"holder": "schemathesis"}).json()["lease_id"]
        CLIENT.append(client)
        yield
        CLIENT.clear()
    stop(proc)
    shm.segment_path(SEGMENT).unlink(missing_ok=True)
    shutil.rmtree(DATA_DIR, ignore_errors=True)


def _leave_idle(method: str, path: str) -> None:
    """Stop what a case started before the next case runs: a sweep's workers (a generated grid of
    long plans is hours of CPU on two cores), a running plan (a generated 2158 s multisine once
    ran on under every later case), a calibration sequence and a queued campaign (the coverage
    phase adds hundreds of them, up to 10 000 runs each: left queued, every later look at the
    queue reads them all, and the suite's time once went from 40 s to 470 s)."""
    if method.upper() != "POST":
        return
    if path.startswith("/api/sweeps"):
        APP.state.services.sweeps.stop_all(timeout_s=1.0)
        return
    headers = {**AUTH, "X-Lease": LEASE["id"]}
    client = CLIENT[0]  # the module fixture's (one portal; a client per case would start a thread each)
    if path.startswith("/api/queue"):
        client.post("/api/queue/clear", headers=headers)
    if path.startswith(("/api/experiments", "/api/calibration", "/api/queue")):
        cur = client.get("/api/experiments/current", headers=headers).json()
        if cur.get("active"):
            client.post(f"/api/experiments/{cur['run_id']}/abort", headers=headers)
        client.delete("/api/calibration/sequence", headers=headers)


@schema.parametrize()
@settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_error(case) -> None:  # type: ignore[no-untyped-def]
    try:
        case.call_and_validate(headers={**AUTH, "X-Lease": LEASE["id"]}, checks=[not_a_server_error])
    finally:
        _leave_idle(case.method, case.path)
