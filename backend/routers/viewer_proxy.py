"""The 3D view through the API server: viser's HTTP and WebSocket, proxied behind the token.

The viewer process (`python -m backend.viewer`) listens on localhost only; the browser
reaches it as `{api}/viewer/?token=T` and never talks to viser directly.

How viser 1.1.1's client finds its WebSocket (client/src/App.tsx, getDefaultServerFromUrl):
it takes the page's own `window.location.href`, swaps http(s) for ws(s), drops the query
string and one trailing slash. A page loaded at `/viewer/?token=T` therefore opens
`ws://{api}/viewer`, with no token in it. So this router

- serves the page at `/viewer/` (a bare `/viewer` redirects there, so the page's base is
  right) and any file under it, from `{viser_url}/...`;
- sets the `softarm_token` cookie when the page is fetched with a valid `?token=`, so the
  WebSocket handshake (same origin) carries the token;
- accepts the WebSocket at `/viewer` and at any path under `/viewer/`, checks the token
  (`token` query parameter, `softarm_token` cookie or `Authorization: Bearer`), opens the
  same path on viser with the client's subprotocols (viser rejects a client whose
  `viser-v<version>` subprotocol does not match) and pumps frames both ways.

The token check is one plain function, `valid_token(token: str | None) -> bool` (the server
passes backend.deps.valid_token bound to its settings), applied by the server's one
backend.deps.authorized, so HTTP and WebSocket, here and on every other route, take the same
decision with the same function; the cookie is backend.deps.set_token_cookie.

Only True accepts: False, None or an exception rejects (fails closed; an exception is
logged). A rejected WebSocket is accepted and closed with 4401 so the browser sees the code;
viser down gives 502 (HTTP) or close 1011 (WebSocket).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from urllib.parse import urlencode, urlsplit, urlunsplit

import httpx
import websockets
import websockets.asyncio.client
import websockets.exceptions
from fastapi import APIRouter, Depends, HTTPException, Request, Response, WebSocket
from fastapi.responses import RedirectResponse
from starlette.requests import HTTPConnection
from starlette.websockets import WebSocketState
from websockets.typing import Subprotocol

from backend.deps import (
    TOKEN_COOKIE,
    TOKEN_QUERY,
    WS_CLOSE_UNAUTHORIZED,
    TokenValidator,
    accepts,
    authorized,
    set_token_cookie,
    token_candidates,
    unauthorized,
)

log = logging.getLogger(__name__)

WS_CLOSE_UPSTREAM_DOWN = 1011
# Request headers worth passing to viser's static file server, and response headers back.
FORWARD_REQUEST_HEADERS = ("accept", "accept-encoding", "accept-language", "user-agent")
FORWARD_RESPONSE_HEADERS = ("content-type", "content-encoding", "cache-control", "etag", "last-modified")
# Close codes a peer may not send (RFC 6455 §7.4.1): they mean "none given" or "abnormal".
_RESERVED_CLOSE_CODES = {1005, 1006, 1015}

# -- URLs ------------------------------------------------------------------------------------


def _upstream_urls(viser_url: str) -> tuple[str, str]:
    """(http base, ws base) of the viser server, without a trailing slash."""
    parts = urlsplit(viser_url if "://" in viser_url else f"http://{viser_url}")
    if parts.scheme not in ("http", "https"):
        raise ValueError(f"viser_url: http:// or https:// expected (got {viser_url!r})")
    path = parts.path.rstrip("/")
    http = urlunsplit((parts.scheme, parts.netloc, path, "", ""))
    ws = urlunsplit(("wss" if parts.scheme == "https" else "ws", parts.netloc, path, "", ""))
    return http, ws


def _query_without_token(conn: HTTPConnection) -> str:
    return urlencode([(k, v) for k, v in conn.query_params.multi_items() if k != TOKEN_QUERY])


def _close_code(code: int | None) -> int:
    """A close code we may pass on to the other side (1005 "none given" → 1000; abnormal → 1011)."""
    if code == 1005:
        return 1000
    if code is None or code in _RESERVED_CLOSE_CODES or not 1000 <= code < 5000:
        return WS_CLOSE_UPSTREAM_DOWN
    return code


# -- the router ------------------------------------------------------------------------------


def viewer_router(
    viser_url: str,
    valid_token: TokenValidator,
    *,
    prefix: str = "/viewer",
    timeout_s: float = 10.0,
) -> APIRouter:
    """Routes proxying the viser server at viser_url under `prefix`, behind the token.

    Args:
        viser_url: where the viewer process listens, e.g. "http://127.0.0.1:8080".
        valid_token: `(token: str | None) -> bool`, for HTTP and WebSocket alike.
        prefix: the path the view is served at (the page is `{prefix}/`).
        timeout_s: for viser's HTTP answers and WebSocket handshake.
    """
    http_base, ws_base = _upstream_urls(viser_url)
    prefix = "/" + prefix.strip("/")

    async def require_token(request: Request) -> None:
        if not authorized(request, valid_token):
            raise unauthorized()

    guard = [Depends(require_token)]
    router = APIRouter(tags=["viewer"])
    verify = http_base.startswith("https:")  # a plain-http localhost client skips building an SSL context

    # Out of the OpenAPI schema: viser's files are opaque, not part of the typed API.
    @router.get(prefix, dependencies=guard, include_in_schema=False)
    async def viewer_redirect(request: Request) -> RedirectResponse:
        """The page must be loaded at `{prefix}/`: its WebSocket URL and relative files follow it.

        The Location is relative ("viewer/?..."), so it stays right behind another proxy or a root_path.
        """
        query = request.url.query
        return RedirectResponse(request.url.path.rsplit("/", 1)[-1] + "/" + (f"?{query}" if query else ""), 307)

    @router.get(prefix + "/{path:path}", dependencies=guard, include_in_schema=False)
    async def viewer_http(request: Request, path: str) -> Response:
        """viser's client files; 502 when the viewer process is not running."""
        query = _query_without_token(request)
        url = f"{http_base}/{path}" + (f"?{query}" if query else "")
        headers = {k: v for k in FORWARD_REQUEST_HEADERS if (v := request.headers.get(k)) is not None}
        try:
            async with (
                httpx.AsyncClient(timeout=timeout_s, trust_env=False, verify=verify) as client,
                client.stream("GET", url, headers=headers) as upstream,
            ):
                body = b"".join([chunk async for chunk in upstream.aiter_raw()])  # still encoded (gzip)
        except httpx.HTTPError as exc:
            log.warning("viewer proxy: %s unreachable: %r", url, exc)
            raise HTTPException(
                status_code=502,
                detail=f"3D viewer not reachable at {http_base} ({type(exc).__name__}): "
                "is `python -m backend.viewer` running?",
            ) from None
        out = {k: v for k in FORWARD_RESPONSE_HEADERS if (v := upstream.headers.get(k)) is not None}
        response = Response(content=body, status_code=upstream.status_code, headers=out)
        query_token = request.query_params.get(TOKEN_QUERY)
        if query_token and accepts(valid_token, query_token):
            set_token_cookie(response, request, query_token)  # the page's WebSocket URL drops the query
        return response

    async def viewer_ws(websocket: WebSocket) -> None:
        """viser's WebSocket, pumped both ways; 4401 without a valid token, 1011 when viser is down."""
        requested = list(websocket.scope.get("subprotocols") or [])
        if not authorized(websocket, valid_token):
            await websocket.accept(subprotocol=requested[0] if requested else None)
            await websocket.close(code=WS_CLOSE_UNAUTHORIZED, reason="token: missing or wrong")
            return
        path = websocket.path_params.get("path", "")
        query = _query_without_token(websocket)
        url = f"{ws_base}/{path}" + (f"?{query}" if query else "")
        try:
            upstream = await websockets.asyncio.client.connect(
                url,
                subprotocols=[Subprotocol(p) for p in requested] or None,
                compression=None,  # viser turns it off too: its messages are already compact
                max_size=None,  # viser allows 50 MB messages (scene assets)
                proxy=None,
                open_timeout=timeout_s,
            )
        except (OSError, TimeoutError, websockets.exceptions.WebSocketException) as exc:
            log.warning("viewer proxy: WebSocket to %s failed: %r", url, exc)
            await websocket.accept(subprotocol=requested[0] if requested else None)
            await websocket.close(code=WS_CLOSE_UPSTREAM_DOWN, reason="3D viewer not reachable")
            return
        await websocket.accept(subprotocol=upstream.subprotocol)
        log.info("viewer proxy: WebSocket %s ↔ %s open", websocket.client, url)
        try:
            await _pump(websocket, upstream)
        finally:
            await upstream.close()
            log.info("viewer proxy: WebSocket %s closed (viser side %s)", websocket.client, upstream.close_code)

    router.add_api_websocket_route(prefix, viewer_ws)
    router.add_api_websocket_route(prefix + "/{path:path}", viewer_ws)
    return router


async def _pump(client: WebSocket, upstream: websockets.asyncio.client.ClientConnection) -> None:
    """Copy frames both ways until either side closes; then close the other with its code."""

    async def client_to_upstream() -> int:
        while True:
            msg = await client.receive()
            if msg["type"] == "websocket.disconnect":
                return int(msg.get("code", 1000))
            if msg.get("bytes") is not None:
                await upstream.send(msg["bytes"])
            elif msg.get("text") is not None:
                await upstream.send(msg["text"])

    async def upstream_to_client() -> None:
        async for data in upstream:  # ends on a clean close, raises on an abnormal one
            if isinstance(data, bytes):
                await client.send_bytes(data)
            else:
                await client.send_text(data)

    down = asyncio.create_task(upstream_to_client())
    up = asyncio.create_task(client_to_upstream())
    done, pending = await asyncio.wait({down, up}, return_when=asyncio.FIRST_COMPLETED)
    for task in pending:
        task.cancel()
    await asyncio.gather(*pending, return_exceptions=True)
    for task in done:
        if not task.cancelled() and (exc := task.exception()) is not None:
            log.debug("viewer proxy: pump ended: %r", exc)
    if up in done and not up.cancelled() and up.exception() is None:
        await upstream.close(code=_close_code(up.result()), reason="browser closed")
        return
    if client.application_state == WebSocketState.CONNECTED and client.client_state == WebSocketState.CONNECTED:
        code = _close_code(upstream.close_code)
        with contextlib.suppress(RuntimeError, OSError):
            await client.close(code=code, reason=(upstream.close_reason or "3D viewer closed")[:120])


__all__ = ["TOKEN_COOKIE", "token_candidates", "viewer_router"]
