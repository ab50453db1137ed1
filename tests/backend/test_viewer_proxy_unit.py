"""The viewer proxy without a viewer: the one token check, 401/4401, 502/1011 when viser is down."""

from __future__ import annotations

import functools
import socket

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from app.settings import Settings
from backend.deps import valid_token
from backend.routers.viewer_proxy import TOKEN_COOKIE, WS_CLOSE_UNAUTHORIZED, viewer_router

TOKEN = "unit-token-0123456789"


def valid(token: str | None) -> bool:
    return token == TOKEN


def _dead_url() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"http://127.0.0.1:{port}"  # nothing listens there once the socket is closed


@pytest.fixture
def client() -> TestClient:
    app = FastAPI()
    app.include_router(viewer_router(_dead_url(), valid))
    # The server's own check, bound to its settings as backend.main mounts it.
    settings = Settings(token=TOKEN)
    app.include_router(viewer_router(_dead_url(), functools.partial(valid_token, settings), prefix="/viewer-dep"))
    return TestClient(app)


@pytest.mark.parametrize("prefix", ["/viewer", "/viewer-dep"])
def test_without_the_token_it_is_401(client: TestClient, prefix: str) -> None:
    for path in (f"{prefix}/", f"{prefix}/index.html", prefix):
        r = client.get(path, follow_redirects=False)
        assert r.status_code == 401, (path, r.text)
    assert client.get(f"{prefix}/?token=wrong").status_code == 401


def test_the_plain_check_takes_the_token_from_header_query_or_cookie(client: TestClient) -> None:
    # viser is down here: getting past the token check shows as 502.
    assert client.get("/viewer/", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 502
    assert client.get(f"/viewer/?token={TOKEN}").status_code == 502
    client.cookies.set(TOKEN_COOKIE, TOKEN)
    assert client.get("/viewer/").status_code == 502


def test_viser_down_is_a_502_that_says_so(client: TestClient) -> None:
    r = client.get(f"/viewer-dep/?token={TOKEN}")
    assert r.status_code == 502
    assert "3D viewer not reachable" in r.json()["detail"]


def test_the_bare_prefix_redirects_to_the_page_keeping_the_query(client: TestClient) -> None:
    r = client.get(f"/viewer?token={TOKEN}", follow_redirects=False)
    assert r.status_code == 307
    assert r.headers["location"] == f"viewer/?token={TOKEN}"  # relative: right behind any root path


@pytest.mark.parametrize("path", ["/viewer", "/viewer/", "/viewer-dep"])
def test_a_websocket_without_the_token_is_closed_4401(client: TestClient, path: str) -> None:
    with client.websocket_connect(path, subprotocols=["viser-v1.1.1"]) as ws:
        assert ws.accepted_subprotocol == "viser-v1.1.1"  # accepted, so the browser sees the code
        with pytest.raises(WebSocketDisconnect) as exc:
            ws.receive_bytes()
    assert exc.value.code == 4401


def test_a_websocket_with_the_token_but_viser_down_is_closed_1011(client: TestClient) -> None:
    with client.websocket_connect(f"/viewer?token={TOKEN}") as ws, pytest.raises(WebSocketDisconnect) as exc:
        ws.receive_bytes()
    assert exc.value.code == 1011
    client.cookies.set(TOKEN_COOKIE, TOKEN)
    with client.websocket_connect("/viewer-dep") as ws, pytest.raises(WebSocketDisconnect) as exc:
        ws.receive_bytes()
    assert exc.value.code == 1011


def test_checks_fail_closed() -> None:
    def sloppy(token: str | None) -> None:  # forgot to return a bool: rejects everything
        return None

    def truthy(token: str | None) -> str:  # not True: rejects too
        return "yes"

    def broken(token: str | None) -> bool:
        raise RuntimeError("no settings")

    expected = {"/sloppy": 401, "/truthy": 401, "/broken": 401, "/good": 502}
    app = FastAPI()
    app.include_router(viewer_router(_dead_url(), sloppy, prefix="/sloppy"))  # type: ignore[arg-type]
    app.include_router(viewer_router(_dead_url(), truthy, prefix="/truthy"))  # type: ignore[arg-type]
    app.include_router(viewer_router(_dead_url(), broken, prefix="/broken"))
    app.include_router(viewer_router(_dead_url(), valid, prefix="/good"))
    client = TestClient(app)
    for prefix, status in expected.items():
        assert client.get(f"{prefix}/?token={TOKEN}").status_code == status, prefix
        # The WebSocket takes the same decision (1011: accepted, then viser is down).
        with client.websocket_connect(f"{prefix}?token={TOKEN}") as ws, pytest.raises(WebSocketDisconnect) as exc:
            ws.receive_bytes()
        assert exc.value.code == (WS_CLOSE_UNAUTHORIZED if status == 401 else 1011), prefix
