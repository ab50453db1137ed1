"""Replays in the 3D view: a recorded run's samples drawn by the same geometry as the live joint.

`RecordedRun` turns a run file into frames (a sample, a state, the run's own plant's geometry)
at any run time. `ReplayFollower` follows the API server's replay transport (backend/replay.py)
over `/ws/events`, fetches the run's HDF5 file through the API (so the viewer needs no data
directory and sees what a client would download) and says which frame to draw now.
"""

from __future__ import annotations

import json
import logging
import math
import tempfile
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import websockets.exceptions
import websockets.sync.client
from numpy.typing import NDArray

from app.experiments.runfile import RunMeta, read_joints
from backend.viewer._geometry import TestbedGeometry
from backend.viewer._source import JointFrame, Snapshot

log = logging.getLogger(__name__)

FETCH_TIMEOUT_S = 30.0
VIEW_CHANNELS = ("angle_rad", "reference_rad", "dp_cmd_kgcm2", "p1_kgcm2", "p2_kgcm2", "fault")
"""What a frame draws (scene_pose, scene_caption, readout): the run's other channels are not kept."""


@dataclass(frozen=True)
class RecordedRun:
    """One run's samples on a run-time axis from 0, with what the view needs beside them."""

    meta: RunMeta
    t_s: NDArray[np.float64]
    channels: dict[str, NDArray[np.float64]]
    geometry: TestbedGeometry
    load_kg: float  # a load plan's mass, drawn from attach_at_s on (0 for every other plan)
    load_at_s: float
    fault_t_s: float  # run time of the first faulted sample (NaN if none)
    others: tuple[tuple[str, dict[str, NDArray[np.float64]], TestbedGeometry], ...] = ()
    """A rig run's other joints: name, channels, geometry (from the rig's description)."""

    @classmethod
    def from_file(cls, path: str | Path) -> RecordedRun:
        """The run in the file at `path` (ValueError for one with no samples)."""
        meta, joints = read_joints(path)
        data = joints.pop(meta.joint or "") if (meta.joint or "") in joints else next(iter(joints.values()))
        t = np.asarray(data["t_s"], dtype=np.float64)
        if t.size == 0:
            raise ValueError(f"run {meta.run_id}: no samples")
        t = t - t[0]
        plan = meta.plan
        load_kg = float(plan.get("mass_kg", 0.0)) if plan.get("kind") == "load" else 0.0
        faulted = np.flatnonzero(np.nan_to_num(data.get("fault", np.zeros_like(t))) != 0.0)
        return cls(
            meta=meta,
            t_s=t,
            channels={k: np.asarray(v, dtype=np.float64) for k, v in data.items() if k in VIEW_CHANNELS},
            geometry=TestbedGeometry.from_plant_doc(meta.plant) if meta.plant else TestbedGeometry.from_params(),
            load_kg=load_kg,
            load_at_s=float(plan.get("attach_at_s", 0.0) or 0.0),
            fault_t_s=float(t[faulted[0]]) if faulted.size else math.nan,
            others=tuple((name, {k: np.asarray(v, dtype=np.float64) for k, v in chans.items() if k in VIEW_CHANNELS},
                          _joint_geometry(meta, name)) for name, chans in joints.items() if name != (meta.joint or "")),
        )  # fmt: skip

    @property
    def duration_s(self) -> float:
        """Run time of the last sample."""
        return float(self.t_s[-1])

    def index_at(self, t_s: float) -> int:
        """The last sample at or before run time t_s (the first before the start, the last after the end)."""
        i = int(np.searchsorted(self.t_s, t_s, side="right")) - 1
        return min(max(i, 0), self.t_s.size - 1)

    def snapshot(self, t_s: float, speed: float, playing: bool, info: Mapping[str, Any]) -> Snapshot:
        """The frame at run time t_s, as the live view's Snapshot with status "replay"."""
        i = self.index_at(t_s)
        sample = {name: float(v[i]) for name, v in self.channels.items()}
        sample["t_s"] = float(self.t_s[i])
        fault = sample.get("fault", 0.0)
        state = {
            "fault": fault if math.isfinite(fault) else 0.0,
            "fault_t_s": self.fault_t_s,
            "load_kg": self.load_kg if t_s >= self.load_at_s else 0.0,
            "reference_rad": sample.get("reference_rad", 0.0),
        }
        others = tuple(
            JointFrame(name, {k: float(v[i]) for k, v in chans.items()} | {"t_s": sample["t_s"]},
                       {**state, "reference_rad": float(chans["reference_rad"][i]) if "reference_rad" in chans else 0.0,
                        "load_kg": 0.0}, g)
            for name, chans, g in self.others
        )  # fmt: skip
        how = "playing" if playing else "paused"
        message = f"replay of {self.meta.run_id}: t = {t_s:.2f} of {self.duration_s:.2f} s ({speed:g}×, {how})"
        return Snapshot("replay", message, sample=sample, state=state, info=info, geometry=self.geometry,
                        recorded=(self.meta.run_id, self.meta.controller), name=self.meta.joint or "",
                        others=others)  # fmt: skip


def _joint_geometry(meta: RunMeta, name: str) -> TestbedGeometry:
    """A rig run's joint as its rig's description has its plant (the paper's joint if it says none)."""
    for joint in (meta.rig or {}).get("joints", []):
        if isinstance(joint, dict) and joint.get("name") == name and isinstance(joint.get("plant"), dict):
            return TestbedGeometry.from_plant_doc(joint["plant"])
    return TestbedGeometry.from_params()


@dataclass(frozen=True)
class _Transport:
    run_id: str
    t_s: float
    at_s: float  # time.monotonic() when t_s held
    playing: bool
    speed: float
    duration_s: float

    def now_s(self, now: float) -> tuple[float, bool]:
        """(run time now, still playing), held at the end."""
        t = self.t_s + (self.speed * (now - self.at_s) if self.playing else 0.0)
        return min(t, self.duration_s), self.playing and t < self.duration_s


class ReplayFollower:
    """Follows the API server's replay transport in a thread; `frame()` is what to draw now.

    Reconnects (0.5 s doubling to 5 s) when the API server restarts, and asks for the
    transport again on every connect (a change while it was away is not lost). A run that
    cannot be fetched is logged and the view stays live.
    """

    def __init__(self, api_url: str, token: str | None) -> None:
        self.api_url = api_url.rstrip("/")
        self.headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._lock = threading.Lock()
        self._transport: _Transport | None = None
        self._run: RecordedRun | None = None
        self._version = -1  # the newest transport state taken (a reconnect starts again)
        self._failed: str | None = None  # a run that could not be loaded (not fetched again until another is asked)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._follow, name="replay-follower", daemon=True)

    def start(self) -> ReplayFollower:
        """Follow in a thread of its own (a daemon: it never holds the viewer's exit)."""
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop following (within half a second)."""
        self._stop.set()

    def frame(self, info: Mapping[str, Any]) -> Snapshot | None:
        """The replay's frame now, or None when the view should be live."""
        with self._lock:
            tr, run = self._transport, self._run
        if tr is None or run is None or run.meta.run_id != tr.run_id:
            return None
        t_s, playing = tr.now_s(time.monotonic())
        return run.snapshot(t_s, tr.speed, playing, info)

    # -- the thread ----------------------------------------------------------------------

    def apply(self, state: Mapping[str, Any]) -> None:
        """Take a transport state (GET /api/viewer/replay or a `replay` event); loads a new run.

        An older state than one taken (by its version) is dropped. While a new run loads, and if
        it cannot be loaded, the view is live, never the previous run under the new one's name.
        """
        version = int(state.get("version", 0))
        if version <= self._version:
            return
        self._version = version
        if not state.get("active"):
            with self._lock:
                self._transport = None
            return
        run_id = str(state["run_id"])
        with self._lock:
            run = self._run
        if run is None or run.meta.run_id != run_id:
            with self._lock:
                self._transport = None
            if run_id == self._failed:
                return
            run = self._fetch(run_id)
            if run is None:
                self._failed = run_id
                return
            self._failed = None
        duration_s = min(float(state["duration_s"]) or run.duration_s, run.duration_s)
        tr = _Transport(run_id, float(state["t_s"]), time.monotonic(), bool(state["playing"]), float(state["speed"]),
                        duration_s)  # fmt: skip
        with self._lock:
            self._run, self._transport = run, tr
        how = "playing" if tr.playing else "paused"
        log.info("replay of %s at t = %.2f s (%s, %g×)", run_id, tr.t_s, how, tr.speed)

    def _fetch(self, run_id: str) -> RecordedRun | None:
        url = f"{self.api_url}/api/runs/{run_id}/data"
        try:
            with tempfile.TemporaryDirectory(prefix="softarm-replay-") as tmp:
                path = Path(tmp) / "run.h5"
                with httpx.stream("GET", url, params={"format": "hdf5"}, headers=self.headers,
                                  timeout=FETCH_TIMEOUT_S, trust_env=False) as r:  # fmt: skip
                    r.raise_for_status()
                    with path.open("wb") as f:
                        for chunk in r.iter_bytes():
                            f.write(chunk)
                return RecordedRun.from_file(path)
        except (httpx.HTTPError, OSError, ValueError, KeyError) as exc:
            log.error("replay of %s: cannot load the run (%s); the view stays live", run_id, exc)
            return None

    def _follow(self) -> None:
        backoff_s = 0.5
        ws_url = "ws" + self.api_url[4:] + "/ws/events" if self.api_url.startswith("http") else self.api_url
        while not self._stop.is_set():
            try:
                with websockets.sync.client.connect(ws_url, additional_headers=self.headers, open_timeout=5.0) as ws:
                    r = httpx.get(f"{self.api_url}/api/viewer/replay", headers=self.headers, timeout=5.0,
                                  trust_env=False)  # fmt: skip
                    r.raise_for_status()
                    self._version = -1  # a restarted server counts its versions from 0 again
                    self.apply(r.json())
                    backoff_s = 0.5
                    while not self._stop.is_set():
                        try:
                            text = ws.recv(timeout=0.5)
                        except TimeoutError:
                            continue
                        event = json.loads(text)
                        if isinstance(event, dict) and event.get("type") == "replay":
                            self.apply(event)
            except (OSError, websockets.exceptions.WebSocketException, httpx.HTTPError, ValueError) as exc:
                log.debug("replay follower: %s; retrying in %.1f s", exc, backoff_s)
            except Exception:  # the follower must outlive any one bad state or file
                log.exception("replay follower (retrying in %.1f s)", backoff_s)
            self._stop.wait(backoff_s)
            backoff_s = min(backoff_s * 2.0, 5.0)
