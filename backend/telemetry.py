"""Telemetry frames: all samples since the last frame (or decimated, min/max kept), binary or JSON.

Binary frame (little-endian), documented in docs/telemetry.md:

    header  <4sHHHHIQQIId magic b"SATF", version, flags (bit 0: decimated), n_channels,
                          t_channel (the time channel's index), n_samples, first_index (ring
                          index of the first sample), frame_seq, lost (samples lost since the
                          last frame), reserved, t0_s (the first sample's time, float64)
    data    float32[n_channels][n_samples], channel-major, in the order of the hello message;
            the time channel as offsets from t0_s

Time goes as a float64 start and float32 offsets: float32 times alone step by 0.98 ms at
8192 s of uptime (they jitter the 0.5 ms sample period from about an hour); offsets within one frame
are exact to well under a microsecond.
A client first receives one JSON text message {"type": "hello", "channels": [...], ...}.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
import numpy.typing as npt

FRAME_MAX_BYTES = 512 * 1024
"""The most a frame takes on the wire: half of the 1 MiB a WebSocket client accepts by default
(websockets' max_size, browsers' comfort), whatever the backlog. More samples go in several frames."""
_JSON_VALUE_BYTES = 25  # the longest float repr ("-1.2345678901234567e-05") and its ", "

MAGIC = b"SATF"
VERSION = 2
HEADER = struct.Struct("<4sHHHHIQQIId")
FLAG_DECIMATED = 1
NO_TIME_CHANNEL = 0xFFFF


def frame_rows(n_channels: int, fmt: str) -> int:
    """How many samples of n_channels fit in one frame of FRAME_MAX_BYTES (binary: float32 each;
    JSON: each value at its longest)."""
    per_row = n_channels * (4 if fmt == "binary" else _JSON_VALUE_BYTES)
    return max(1, (FRAME_MAX_BYTES - 4096) // max(per_row, 1))  # 4 KiB for the header and the keys


def decimate_minmax(rows: npt.NDArray[np.float64], max_samples: int, t_col: int = 0) -> npt.NDArray[np.float64]:
    """At most max_samples rows per channel, each bucket's min and max kept in time order.

    The rows are split into max_samples/2 buckets; for every channel each bucket contributes
    its minimum and its maximum, in the order they occurred, at the bucket's first and last
    times. Peaks survive, so a plot of the frame looks like a plot of every sample.
    """
    n = rows.shape[0]
    if n <= max_samples or max_samples < 2:
        return rows
    buckets = max_samples // 2
    edges = np.linspace(0, n, buckets + 1).astype(np.int64)
    out = np.empty((2 * buckets, rows.shape[1]))
    for b in range(buckets):
        seg = rows[edges[b] : edges[b + 1]]
        imin = np.argmin(seg, axis=0)
        imax = np.argmax(seg, axis=0)
        first = np.minimum(imin, imax)
        second = np.maximum(imin, imax)
        cols = np.arange(rows.shape[1])
        out[2 * b] = seg[first, cols]
        out[2 * b + 1] = seg[second, cols]
        out[2 * b, t_col] = seg[0, t_col]
        out[2 * b + 1, t_col] = seg[-1, t_col]
    return out


def encode_binary(
    rows: npt.NDArray[np.float64], first_index: int, seq: int, lost: int, decimated: bool, t_col: int | None = 0
) -> bytes:
    """One binary frame: the header, then float32 channel-major arrays, the time channel (t_col;
    None: none) as offsets from the header's float64 t0_s."""
    n, n_ch = rows.shape if rows.size else (0, rows.shape[1] if rows.ndim == 2 else 0)
    data = np.ascontiguousarray(rows.T, dtype=np.float64)
    t0 = 0.0
    if t_col is not None and n:
        t0 = float(data[t_col, 0])
        data[t_col] -= t0
    head = HEADER.pack(MAGIC, VERSION, FLAG_DECIMATED if decimated else 0, n_ch,
                       NO_TIME_CHANNEL if t_col is None else t_col, n, first_index, seq, lost, 0, t0)  # fmt: skip
    return head + data.astype("<f4").tobytes()


def decode_binary(data: bytes) -> dict[str, Any]:
    """The inverse of encode_binary (for clients in Python and the tests): the channels as float64,
    the time channel t0_s + its offsets."""
    magic, version, flags, n_ch, t_col, n, first, seq, lost, _, t0 = HEADER.unpack_from(data)
    if magic != MAGIC or version != VERSION:
        raise ValueError("not a softarm telemetry frame of this version")
    arr = np.frombuffer(data, dtype="<f4", offset=HEADER.size, count=n_ch * n).reshape(n_ch, n).astype(np.float64)
    if t_col != NO_TIME_CHANNEL and t_col < n_ch:
        arr[t_col] += t0
    return {"first_index": first, "seq": seq, "lost": lost, "decimated": bool(flags & FLAG_DECIMATED), "data": arr}


def encode_json(
    rows: npt.NDArray[np.float64], channels: tuple[str, ...], first_index: int, seq: int, lost: int, decimated: bool
) -> dict[str, Any]:
    """One JSON frame: every channel as a list (NaN as null)."""
    data = {name: [None if not np.isfinite(v) else float(v) for v in rows[:, i]] for i, name in enumerate(channels)}
    return {"type": "telemetry", "seq": seq, "first_index": first_index, "lost": lost, "decimated": decimated,
            "n": int(rows.shape[0]), "channels": data}  # fmt: skip
