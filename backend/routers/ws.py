"""The WebSockets: telemetry frames and events."""

from __future__ import annotations

import asyncio
import contextlib
from typing import Literal

from fastapi import APIRouter, Query, WebSocket, WebSocketDisconnect

from backend.deps import WS_CLOSE_INVALID, WS_CLOSE_UNAUTHORIZED, authorized, close_with
from backend.telemetry import decimate_minmax, encode_binary, encode_json, frame_rows

router = APIRouter(tags=["websockets"])


@router.websocket("/ws/telemetry")
async def telemetry(
    ws: WebSocket,
    rate_hz: float | None = Query(None, gt=0, le=500),
    format: Literal["binary", "json"] = Query("binary"),
    max_samples: int | None = Query(None, ge=2, le=100_000, description="Decimate to at most this many per channel."),
    joint: str | None = Query(
        None,
        max_length=32,
        description="One joint's channels, by their own names (default: "
        "every column; a rig's named `<joint>.<channel>`).",
    ),
) -> None:
    """Frames of every sample since the last frame, at rate_hz; a slow client loses old samples."""
    if not authorized(ws):
        await close_with(ws, WS_CLOSE_UNAUTHORIZED, "token: missing or wrong")
        return
    hub = ws.app.state.hub
    rate = rate_hz or ws.app.state.services.settings.telemetry_hz
    sub = hub.subscribe(max_rows=max(4000, int(4 * 2000 / rate)))
    try:
        names, columns = hub.joint_columns(joint)
    except ValueError as exc:
        hub.unsubscribe(sub)
        await close_with(ws, WS_CLOSE_INVALID, str(exc))
        return
    await ws.accept()
    await ws.send_json({"type": "hello", "channels": list(names), "format": format, "rate_hz": rate,
                        "joint": joint, "joints": list(hub.joints), "layout": "docs/telemetry.md"})  # fmt: skip
    t_col = names.index("t_s") if "t_s" in names else None
    per_frame = frame_rows(len(names), format)  # a frame stays under 1 MiB whatever the backlog
    decimate_to = None if max_samples is None else min(max_samples, per_frame)  # "at most": what fits in one
    seq = 0
    loop = asyncio.get_running_loop()
    period = 1.0 / rate
    next_t = loop.time()
    try:
        while True:
            # Absolute schedule: a late frame does not push the next ones back (no drift).
            next_t = max(next_t + period, loop.time() - period)
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            rows, first, lost = sub.take()
            if rows is None:
                continue
            rows = rows[:, columns]
            decimated = decimate_to is not None and rows.shape[0] > decimate_to
            if decimated:
                rows = decimate_minmax(rows, decimate_to, t_col=t_col or 0)  # type: ignore[arg-type]
            # A backlog (a slow client, a low rate) goes in consecutive frames, each continuing the last.
            for start in range(0, rows.shape[0], per_frame):
                part = rows[start : start + per_frame]
                seq += 1
                if format == "binary":
                    await ws.send_bytes(encode_binary(part, first + start, seq, lost, decimated, t_col))
                else:
                    await ws.send_json(encode_json(part, names, first + start, seq, lost, decimated))
                lost = 0  # told once, in the first frame after the loss
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        hub.unsubscribe(sub)
        with contextlib.suppress(RuntimeError):
            await ws.close()


@router.websocket("/ws/events")
async def events(ws: WebSocket) -> None:
    """Mode and gain changes, trips, runs started/progress/finished, lease changes."""
    if not authorized(ws):
        await close_with(ws, WS_CLOSE_UNAUTHORIZED, "token: missing or wrong")
        return
    await ws.accept()
    bus = ws.app.state.services.events
    q = bus.subscribe()
    try:
        while True:
            event = await q.get()
            await ws.send_json(event)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        bus.unsubscribe(q)
