"""The 3D view end to end: a control process, the viewer process, and the proxy in a real uvicorn.

viser's frames are [8 bytes msgpack length][8 bytes compressed length][zstd(msgpack)][raw
buffers] (viser/infra/_infra.py, _message_producer); the texts the view shows (banner,
labels) are plain UTF-8 in the decompressed msgpack, so the tests look for those bytes.
"""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import httpx
import msgspec
import pytest
import viser
import zstandard
from fastapi import FastAPI, Header, HTTPException
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

from app.control.layout import Fault
from app.rt import shm
from app.rt.client import ControlClient
from backend.routers.viewer_proxy import TOKEN_COOKIE, viewer_router
from backend.viewer import send_estop
from tests.system.procs import LOG_DIR, ServedApp, start_control, stop, wait_for

pytestmark = pytest.mark.system

TOKEN = "viewer-test-token-0123456789"
VISER_PROTOCOL = Subprotocol(f"viser-v{viser.__version__}")  # viser refuses a client of another version
ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# -- the API server's side: a token check like backend.deps.valid_token ----------------------


def valid_token(token: str | None) -> bool:
    return token == TOKEN


class Api(ServedApp):
    """The proxy mounted in a small FastAPI app under uvicorn, in a thread; records e-stops."""

    def __init__(self, port: int, viser_port: int, segment: str) -> None:
        self.estops: list[str | None] = []
        app = FastAPI()
        viser_url = f"http://127.0.0.1:{viser_port}"
        app.include_router(viewer_router(viser_url, valid_token))

        @app.post("/api/estop")
        def estop(authorization: Annotated[str | None, Header()] = None) -> dict[str, str]:
            self.estops.append(authorization)
            if authorization != f"Bearer {TOKEN}":
                raise HTTPException(status_code=401, detail="token: missing or wrong")
            client = ControlClient(segment)  # what backend/routers/system.py does, minus the audit
            try:
                client.estop()
            finally:
                client.close()
            return {"detail": "tripped"}

        super().__init__(app, lifespan="off", port=port)


class Control:
    """The control process on one segment, which a test may kill and start again."""

    def __init__(self) -> None:
        self.name = f"softarm-viewer-{uuid.uuid4().hex[:8]}"
        self.proc = start_control(self.name)

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def restart(self) -> None:
        self.proc = start_control(self.name)

    def close(self) -> None:
        stop(self.proc)
        shm.segment_path(self.name).unlink(missing_ok=True)


@pytest.fixture(scope="module")
def control() -> Iterator[Control]:
    c = Control()
    yield c
    c.close()


@pytest.fixture(scope="module")
def ports() -> tuple[int, int]:
    """(viewer, API server)."""
    return free_port(), free_port()


@pytest.fixture(scope="module")
def viewer(control: Control, ports: tuple[int, int]) -> Iterator[tuple[subprocess.Popen[bytes], Path]]:
    viser_port, api_port = ports
    log = LOG_DIR / f"{control.name}-viewer.log"
    with log.open("wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "backend.viewer", "--segment", control.name, "--port", str(viser_port),
             "--rate-hz", "30", "--api-url", f"http://127.0.0.1:{api_port}", "--token", TOKEN, "-v"],
            stdout=out, stderr=subprocess.STDOUT, cwd=ROOT,
        )  # fmt: skip

    def serving() -> bool:
        if proc.poll() is not None:
            raise RuntimeError(f"viewer died: {log.read_text()}")
        try:
            return httpx.get(f"http://127.0.0.1:{viser_port}/", timeout=1.0, trust_env=False).status_code == 200
        except httpx.HTTPError:
            return False

    try:
        wait_for(serving, timeout_s=20.0)
        yield proc, log
    finally:
        stop(proc)


@pytest.fixture(scope="module")
def proxy(viewer: tuple[subprocess.Popen[bytes], Path], ports: tuple[int, int], control: Control) -> Iterator[Api]:
    with Api(ports[1], ports[0], control.name) as a:
        yield a


def ws_connect(api: Api, path: str = "/viewer", cookie: str | None = TOKEN) -> ClientConnection:
    headers = {"Cookie": f"{TOKEN_COOKIE}={cookie}"} if cookie else None
    return connect(f"ws://127.0.0.1:{api.port}{path}", subprotocols=[VISER_PROTOCOL], additional_headers=headers,
                   proxy=None, max_size=None, compression=None, open_timeout=5.0)  # fmt: skip


def payload(frame: bytes) -> bytes:
    """The msgpack part of one viser frame, decompressed."""
    n_compressed = int.from_bytes(frame[8:16], "little")
    return zstandard.ZstdDecompressor().decompress(frame[16 : 16 + n_compressed])


def messages(frame: bytes) -> list[dict[str, object]]:
    """viser's messages in one frame (each a dict with its "type")."""
    return list(msgspec.msgpack.decode(payload(frame))["messages"])


def find_button(ws: ClientConnection, label: str, timeout_s: float = 10.0) -> str:
    """The uuid of the GUI button with this label (from the replay a new client gets)."""
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        frame = ws.recv(timeout=left)
        assert isinstance(frame, bytes)
        for m in messages(frame):
            props = m.get("props")
            if m.get("type") == "GuiButtonMessage" and isinstance(props, dict) and props.get("label") == label:
                return str(m["uuid"])
    raise AssertionError(f"no button {label!r}")


def click(ws: ClientConnection, uuid: str) -> None:
    """What the browser sends for a click: a camera first (viser registers a client on its first
    camera message and ignores GUI events from unregistered ones), then the button's value."""
    camera = {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.5, -0.5, 0.5],
              "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 480, "image_width": 640,
              "look_at": [0.0, 0.0, 0.2], "up_direction": [0.0, 0.0, 1.0]}  # fmt: skip
    ws.send(msgspec.msgpack.encode(camera))
    time.sleep(0.2)
    ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": True}}))


def read_until(ws: ClientConnection, *patterns: bytes, timeout_s: float = 10.0) -> int:
    """Read viser's frames until every pattern has been seen; returns how many frames it took."""
    deadline = time.monotonic() + timeout_s
    missing = set(patterns)
    n = 0
    while (left := deadline - time.monotonic()) > 0:
        try:
            msg = ws.recv(timeout=left)
        except TimeoutError:
            break
        n += 1
        if isinstance(msg, bytes):
            text = payload(msg)
            missing = {p for p in missing if p not in text}
            if not missing:
                return n
    raise AssertionError(f"no frame with {sorted(missing)!r} within {timeout_s} s ({n} frames)")


# -- the tests, in order: the last one kills and restarts the control process ---------------


def test_without_the_token_the_proxy_answers_401(proxy: Api) -> None:
    for path in ("/viewer/", "/viewer/?token=wrong", "/viewer/index.html"):
        r = httpx.get(proxy.url + path, trust_env=False)
        assert r.status_code == 401, path
    with ws_connect(proxy, cookie="wrong") as ws, pytest.raises(ConnectionClosed) as exc:
        ws.recv(timeout=5.0)
    assert exc.value.rcvd is not None and exc.value.rcvd.code == 4401


def test_with_the_token_the_index_page_comes_through_and_sets_the_cookie(proxy: Api) -> None:
    direct = httpx.get(f"http://127.0.0.1:{proxy.port}/viewer/", headers={"Authorization": f"Bearer {TOKEN}"},
                       trust_env=False)  # fmt: skip
    assert direct.status_code == 200
    assert direct.headers["content-type"].startswith("text/html")
    assert b"<html" in direct.content.lower() and len(direct.content) > 100_000  # viser's single-file client
    r = httpx.get(f"{proxy.url}/viewer?token={TOKEN}", follow_redirects=True, trust_env=False)
    assert r.status_code == 200 and r.url.path == "/viewer/"
    assert r.content == direct.content  # gzip passed through and decoded by the client
    assert r.cookies.get(TOKEN_COOKIE) == TOKEN  # the WebSocket URL drops ?token=: the cookie carries it


def test_a_websocket_through_the_proxy_gets_viser_messages(proxy: Api) -> None:
    # The browser's URL for a page at /viewer/ is ws://host/viewer (viser's client strips the
    # query and the trailing slash), with the cookie; a script may give ?token= instead.
    for path, cookie in (("/viewer", TOKEN), ("/viewer/", TOKEN), (f"/viewer?token={TOKEN}", None)):
        with ws_connect(proxy, path, cookie) as ws:
            assert ws.subprotocol == VISER_PROTOCOL
            first = ws.recv(timeout=10.0)
            assert isinstance(first, bytes) and len(first) > 0
            if b"Control process live" not in payload(first):  # the banner: the view is attached
                read_until(ws, b"Control process live")


def test_the_estop_button_goes_through_the_api_and_the_view_shows_the_trip(proxy: Api, control: Control) -> None:
    client = ControlClient(control.name)
    try:
        with ws_connect(proxy) as ws:
            button = find_button(ws, "E-STOP")
            read_until(ws, b"Control process live")
            n = len(proxy.estops)
            click(ws, button)
            wait_for(lambda: len(proxy.estops) > n, timeout_s=5.0)
            assert proxy.estops[-1] == f"Bearer {TOKEN}"  # the viewer's token, to the API server: audited
            wait_for(lambda: client.state()["fault"] == float(Fault.ESTOP), timeout_s=5.0)
            # The trip in the view, and the clicking client's notification of how the stop went.
            read_until(ws, b"TRIPPED: estop", b"through the API server (audited)")
            client.reset()
            read_until(ws, b"Control process live")
    finally:
        client.close()


def test_the_estop_falls_back_to_the_loop_when_the_api_refuses_it(proxy: Api, control: Control) -> None:
    client = ControlClient(control.name)
    try:
        for api_url, token in ((proxy.url, "wrong-token"), ("http://127.0.0.1:9", TOKEN), (None, None)):
            result = send_estop(control.name, api_url, token)
            assert result.ok and result.via == "direct", result
            assert ("not audited" in result.message) == (api_url is not None)
            assert client.state()["fault"] == float(Fault.ESTOP)
            client.reset()
    finally:
        client.close()


def test_the_viewer_shows_the_control_process_down_and_reattaches_to_a_new_one(
    proxy: Api, control: Control, viewer: tuple[subprocess.Popen[bytes], Path]
) -> None:
    proc, log = viewer
    with ws_connect(proxy) as ws:
        read_until(ws, b"Control process live")
        control.kill()
        read_until(ws, b"CONTROL PROCESS DOWN")
        assert proc.poll() is None
        control.restart()
        read_until(ws, b"Control process live", timeout_s=15.0)
    assert proc.poll() is None
    text = log.read_text()
    assert text.count("attached to /dev/shm/") >= 2


def test_the_view_updates_at_its_rate(viewer: tuple[subprocess.Popen[bytes], Path]) -> None:
    _, log = viewer
    rates = wait_for(lambda: [float(x) for x in re.findall(r"view rate ([0-9.]+) Hz", log.read_text())], 10.0)
    assert 20.0 < rates[-1] < 35.0  # 30 Hz asked, on a machine the 2 kHz loop shares
