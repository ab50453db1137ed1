"""The WebSockets in-process: telemetry frames (binary and JSON, decimated) and events."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from app.channels import CHANNELS
from app.settings import Settings
from backend.main import create_app
from backend.telemetry import decimate_minmax, decode_binary, encode_binary
from tests.backend.conftest import AUTH, TOKEN, lease_headers

pytestmark = pytest.mark.system


def test_binary_frames_carry_every_sample_in_order(api: TestClient) -> None:
    with api.websocket_connect(f"/ws/telemetry?token={TOKEN}&rate_hz=20") as ws:
        hello = ws.receive_json()
        assert hello["type"] == "hello" and hello["channels"] == list(CHANNELS)
        frames = [decode_binary(ws.receive_bytes()) for _ in range(10)]
    indices = []
    for f in frames:
        assert f["data"].shape[0] == len(CHANNELS) and not f["decimated"]
        indices.extend(range(f["first_index"], f["first_index"] + f["data"].shape[1]))
        t = f["data"][0]
        assert np.all(np.diff(t) > 0)
    assert indices == list(range(indices[0], indices[0] + len(indices)))  # no gap, no repeat
    assert len(indices) > 0.3 * 2000  # ~0.5 s of 2 kHz samples over 10 frames at 20 Hz
    assert [f["seq"] for f in frames] == list(range(frames[0]["seq"], frames[0]["seq"] + 10))


def test_json_frames_and_decimation_keep_the_extremes(api: TestClient) -> None:
    with api.websocket_connect(f"/ws/telemetry?token={TOKEN}&rate_hz=5&format=json&max_samples=40") as ws:
        ws.receive_json()
        frame = ws.receive_json()
    assert frame["type"] == "telemetry" and frame["decimated"] is True
    assert all(len(v) <= 40 for v in frame["channels"].values())
    assert set(frame["channels"]) == set(CHANNELS)


def test_decimation_preserves_min_and_max_per_channel() -> None:
    rng = np.random.default_rng(0)
    rows = rng.normal(size=(1000, 3))
    rows[:, 0] = np.arange(1000)
    rows[123, 1] = 50.0  # a spike
    rows[777, 2] = -40.0
    out = decimate_minmax(rows, 100, t_col=0)
    assert out.shape == (100, 3)
    assert out[:, 1].max() == 50.0 and out[:, 2].min() == -40.0
    assert np.all(np.diff(out[:, 0]) >= 0)
    assert decimate_minmax(rows[:50], 100).shape == (50, 3)  # nothing to do


def test_binary_layout_round_trip() -> None:
    rows = np.arange(12, dtype=float).reshape(4, 3)
    f = decode_binary(encode_binary(rows, first_index=7, seq=3, lost=2, decimated=True))
    assert (f["first_index"], f["seq"], f["lost"], f["decimated"]) == (7, 3, 2, True)
    np.testing.assert_array_equal(f["data"], rows.T.astype(np.float32))
    no_time = decode_binary(encode_binary(rows + 0.25, 0, 1, 0, False, t_col=None))["data"]
    np.testing.assert_array_equal(no_time, (rows + 0.25).T.astype(np.float32))


@pytest.mark.parametrize("uptime_s", [0.0, 2000.0, 8192.0, 86_400.0, 30 * 86_400.0])
def test_time_on_the_wire_keeps_the_sample_period_at_any_uptime(uptime_s: float) -> None:
    """A frame of 2 kHz samples after a day or a month of uptime: every time as the loop wrote it,
    to a microsecond, and consecutive samples 0.5 ms apart (float32 times would step by 0.98 ms
    at 8192 s, and repeat)."""
    k0 = round(uptime_s * 2000)
    t = (k0 + np.arange(400)) * 0.0005  # as the loop computes a sample's time: k · dt
    rows = np.column_stack([t, np.sin(t), np.full(t.size, 0.3)])
    got = decode_binary(encode_binary(rows, first_index=k0, seq=1, lost=0, decimated=False, t_col=0))["data"]
    assert np.max(np.abs(got[0] - t)) < 1e-6
    assert np.max(np.abs(np.diff(got[0]) - 0.0005)) < 1e-7
    np.testing.assert_allclose(got[1], np.sin(t), atol=1e-7)  # the others as float32


def test_a_wrong_token_is_refused(api: TestClient) -> None:
    for path in ("/ws/telemetry?token=nope", "/ws/events"):
        with pytest.raises(WebSocketDisconnect) as exc, api.websocket_connect(path) as ws:
            ws.receive_json()
        assert exc.value.code == 4401


def test_events_report_mode_lease_and_trip(api: TestClient) -> None:
    with api.websocket_connect(f"/ws/events?token={TOKEN}") as ws:
        h = lease_headers(api, "eve")
        api.put("/api/controller/mode", headers=h, json={"mode": "pid-chr"})
        api.post("/api/estop", headers=AUTH)
        events: list[dict] = []

        def seen(kind: str, **match: object) -> bool:
            return any(e["type"] == kind and all(e.get(k) == v for k, v in match.items()) for e in events)

        for _ in range(200):
            events.append(ws.receive_json())
            if seen("lease", holder="eve") and seen("mode", mode="pid-chr") and seen("trip", cause="estop"):
                break
    assert seen("lease", holder="eve")
    assert seen("mode", mode="pid-chr")
    assert seen("trip", cause="estop")
    assert [e["seq"] for e in events] == sorted(e["seq"] for e in events)


def test_the_panels_state_health_and_lease_lapse_come_as_events(segment: str, data_dir: Path) -> None:
    """What the panel used to poll for is pushed: health every second, the state when what the
    panel shows of it changes (a set-point here), and a lease that runs out."""
    settings = Settings(segment=segment, token=TOKEN, data_dir=data_dir, lease_s=1.0)
    with TestClient(create_app(settings)) as client, client.websocket_connect(f"/ws/events?token={TOKEN}") as ws:
        h = lease_headers(client, "lapsing")
        client.put("/api/controller/mode", headers=h, json={"mode": "pi-mbpi"})
        assert client.put("/api/setpoint", headers=h, json={"angle_rad": 0.123}).status_code == 200
        events: list[dict] = []

        def first(kind: str, **match: object) -> dict | None:
            return next((e for e in events if e["type"] == kind and all(e.get(k) == v for k, v in match.items())), None)

        for _ in range(400):
            events.append(ws.receive_json())
            state = next((e for e in events if e["type"] == "state" and abs(e["reference_rad"] - 0.123) < 1e-9), None)
            if first("health") and state and first("lease", holder=None, lapsed="lapsing"):
                break
        health = first("health")
        assert health is not None and health["control_alive"] is True and health["timing"]["rate_hz"] > 0
        assert state is not None and state["mode"] == "pi-mbpi" and state["trip"] is None
        assert first("lease", holder=None, lapsed="lapsing") is not None  # nobody released it: it lapsed
        assert client.get("/api/lease", headers=AUTH).json()["held"] is False
        # A state event is a change, or the once-a-second repeat beside a health event (which heals
        # a client that lost one): never two alike without a health event between them.
        keys = ("mode", "law", "reference_rad", "trip", "plan_active", "load_kg", "estimate")
        runs: list[list[dict]] = [[]]
        for e in events:
            if e["type"] == "health":
                runs.append([])
            elif e["type"] == "state":
                runs[-1].append(e)
        assert any(runs)
        for run in runs:
            shown = [[e[k] for k in keys] for e in run]
            assert all(a != b for a, b in itertools.pairwise(shown)), shown
        lease = client.post("/api/lease", headers=AUTH, json={"holder": "cleanup", "force": True}).json()["lease_id"]
        client.put("/api/setpoint", headers={**AUTH, "X-Lease": lease}, json={"angle_rad": 0.0})


@pytest.mark.parametrize(
    ("query", "code", "named"),
    [
        ("rate_hz=0", 4422, "rate_hz"),
        ("rate_hz=1e400", 4422, "rate_hz"),
        ("rate_hz=nan", 4422, "rate_hz"),
        ("format=xml", 4422, "format"),
        ("max_samples=-1", 4422, "max_samples"),
        ("", 4401, "token"),
        ("token=wrong", 4401, "token"),
    ],
)
def test_a_real_client_sees_the_documented_close_code_and_reason(
    served_app: str, query: str, code: int, named: str
) -> None:
    """Over real sockets (uvicorn, a WebSocket client), not the in-process client: a refusal before
    the handshake's accept would be a bare HTTP 403; each is a close code with its one-line reason."""
    import websockets.sync.client
    from websockets.exceptions import ConnectionClosed

    token = "" if "token" in query or named == "token" else f"token={TOKEN}&"
    for path in ("/ws/telemetry",) if named != "token" else ("/ws/telemetry", "/ws/events"):
        url = f"{served_app}{path}?{token}{query}"
        with websockets.sync.client.connect(url, open_timeout=10) as ws, pytest.raises(ConnectionClosed) as exc:
            ws.recv(timeout=10)
        assert exc.value.rcvd is not None and exc.value.rcvd.code == code, (path, exc.value)
        assert exc.value.rcvd.reason.startswith(named), exc.value.rcvd.reason


@pytest.fixture(scope="module")
def served_app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The API server under uvicorn (no control process needed for a refused handshake)."""
    from tests.system.procs import ServedApp

    data = tmp_path_factory.mktemp("ws") / "data"
    with ServedApp(create_app(Settings(segment="softarm-ws-none", token=TOKEN, data_dir=data))) as app:
        yield app.url.replace("http://", "ws://")
