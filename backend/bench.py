"""`softarm bench api`: the server under load, as users run it (`softarm serve --headless`).

Measures how soon a gain change by REST is visible in telemetry, and what N WebSocket
clients at 50 Hz get (frames received, sample-to-client latency) while the loop's lateness
is watched.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import websockets

from app.rt import shm
from app.rt.bench import STARTUP_S
from backend.telemetry import decode_binary
from drivers.process import die_with_parent, terminate
from drivers.realtime import housekeeping_cpus, pin


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _pct(x: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(x), q)) if x else float("nan")


async def _client(url: str, seconds: float, seg: shm.SegmentReader, out: dict[str, Any]) -> None:
    """One telemetry client: frames received and each frame's newest-sample age (ms)."""
    frames = 0
    ages: list[float] = []
    async with websockets.connect(url, max_size=None) as ws:
        await ws.recv()  # hello
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            data = await asyncio.wait_for(ws.recv(), timeout=5.0)
            f = decode_binary(data)  # type: ignore[arg-type]
            frames += 1
            if f["data"].shape[1]:
                newest_t = float(f["data"][0, -1])
                now_t = float(seg.latest()[0])  # type: ignore[index]
                ages.append(1e3 * (now_t - newest_t))
    out["frames"] = frames
    out["ages_ms"] = ages


async def _gain_latency(base: str, token: str, ws_url: str, n: int) -> tuple[list[float], list[float]]:
    """Per change: (PUT answered, first telemetry sample at or after the loop applied it), in ms."""
    auth = {"Authorization": f"Bearer {token}"}
    lat: list[float] = []
    put: list[float] = []
    async with httpx.AsyncClient(base_url=base, headers=auth, timeout=10.0) as http:
        lease = (await http.post("/api/lease", json={"holder": "bench", "force": True})).json()["lease_id"]
        http.headers["X-Lease"] = lease
        await http.put("/api/controller/mode", json={"mode": "pi-mbpi"})
        async with websockets.connect(ws_url, max_size=None) as ws:
            await ws.recv()
            for i in range(n):
                t0 = time.perf_counter()
                r = await http.put(
                    "/api/controller/gains", json={"mode": "pi-mbpi", "gains": {"Kp_pos": 12.0 - 0.01 * (i % 2)}}
                )
                put.append(1e3 * (time.perf_counter() - t0))
                applied_t = r.json()["applied_t_s"]
                while True:
                    f = decode_binary(await ws.recv())  # type: ignore[arg-type]
                    if f["data"].shape[1] and f["data"][0, -1] >= applied_t:
                        break
                lat.append(1e3 * (time.perf_counter() - t0))
    return put, lat


LOOP_FIGURES = (
    "lateness_p99_us",
    "lateness_p999_us",
    "lateness_max_us",
    "compute_p50_us",
    "compute_p999_us",
    "compute_max_us",
    "publish_p99_us",
    "steady",
    "startup_lateness_max_us",
    "startup_compute_max_us",
    "service_count",
    "service_p99_us",
    "service_max_us",
    "link_rtt_count",
    "link_rtt_p50_us",
    "link_rtt_p99_us",
    "link_rtt_p999_us",
    "link_rtt_max_us",
)
"""The loop's statistics the bench reports (steady state's once `steady` is 1; start-up's worst apart)."""


def _count_between(before: dict[str, float], after: dict[str, float], key: str) -> float:
    """A counter's increase between two reads of the statistics (`overruns`, `missed_outer`); across
    the end of start-up (when the counters restart), start-up's own count makes up the difference."""
    if before.get("steady", 1.0) == 0.0 and after.get("steady", 0.0) == 1.0:
        return after[f"startup_{key}"] - before[key] + after[key]
    return after[key] - before[key]


def _burner() -> subprocess.Popen[bytes]:
    """A CPU burner at a normal priority on the CPUs other than the loop's: the load a lab's other
    work puts there. It dies with the bench, however the bench ends."""
    proc = subprocess.Popen([sys.executable, "-c", "while True: pass"], preexec_fn=die_with_parent)
    pin(proc.pid, housekeeping_cpus())
    return proc


def bench_api(
    clients: int = 50,
    seconds: float = 20.0,
    rate_hz: float = 50.0,
    gain_changes: int = 200,
    driver: str = "sim",
    viewer: bool = False,
    burner: bool = False,
) -> dict[str, Any]:
    """Start `softarm serve` (--headless unless `viewer`), load it, and report the figures (and, first,
    the bare loop's lateness on this machine in the same run and under the same burner: the baseline
    the loop's is judged against).

    `driver` "testbed": the serve drives the emulated testbed over UDP (the emulator at its real-time
    settings, as a lab's device keeps its 2 kHz), and the figures add the link's round trips and what
    the device saw. `burner`: a CPU burner on the other CPUs throughout, baseline included."""
    from app.rt.bench import WakeProbe, bare_baseline, device_figures, device_probe, loop_probe
    from drivers.testbed.process import EmulatorProcess

    with contextlib.ExitStack() as stack:  # each child stopped whatever fails, the burner last
        if burner:
            stack.callback(terminate, _burner(), 5.0)
        bare = bare_baseline(min(10.0, seconds))
        name = f"softarm-bench-api-{uuid.uuid4().hex[:6]}"
        port = _free_port()
        token = uuid.uuid4().hex
        data_dir = Path(tempfile.mkdtemp(prefix="softarm-bench-api-"))
        env = {**os.environ, "SOFTARM_PORT": str(port), "SOFTARM_TOKEN": token}
        softarm = str(Path(sys.executable).parent / "softarm")
        extra = [] if viewer else ["--headless"]
        device: EmulatorProcess | None = None
        probe: WakeProbe | None = None
        if driver == "testbed":
            with (data_dir / "emulator.log").open("wb") as log:  # its warnings say when a gap came
                device = EmulatorProcess(log=log)
            stack.callback(device.stop)
            probe = device_probe()
            stack.callback(probe.stop)
            extra += ["--driver", "testbed", "--testbed-addr", device.addr]
        beside = loop_probe()  # started before the serve: its loop takes the CPU with the priority below
        stack.callback(beside.stop)
        proc = subprocess.Popen([softarm, "serve", *extra, "--name", name, "--data-dir", str(data_dir)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                                preexec_fn=die_with_parent)  # fmt: skip
        stack.callback(terminate, proc, 60.0)

        def steady(after_s: float) -> None:
            for wake in (probe, beside):
                if wake is not None:
                    wake.begin(after_s)

        result = _load(proc, name, port, token, clients, seconds, rate_hz, gain_changes, steady)
        for wake in (probe, beside):  # the timed run's window, not the serve's stop
            if wake is not None:
                wake.stop()
    device_counters = device.counters() if device is not None else None  # stopped by the stack
    result["bare_loop_lateness_us"] = bare
    result["loop_probe_us"] = beside.result
    result |= {"driver": driver, "viewer": viewer, "burner": burner, "data_dir": str(data_dir)}
    if driver == "testbed":
        result["device"] = device_figures(device_counters, probe.result if probe is not None else None)
    return result


def _load(
    proc: subprocess.Popen[bytes], name: str, port: int, token: str, clients: int, seconds: float, rate_hz: float,
    gain_changes: int, steady: Callable[[float], None] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """The gain changes, then the clients, against the serve `proc` on `port`: the figures.
    `steady(after_s)` is told, once the loop is up, how long until its steady state begins."""
    # Like every process of softarm but the loop, the clients keep off the loop's CPU.
    pin(os.getpid(), housekeeping_cpus())
    base = f"http://127.0.0.1:{port}"
    ws_url = f"ws://127.0.0.1:{port}/ws/telemetry?token={token}&rate_hz={rate_hz}"
    deadline = time.monotonic() + 60
    while True:
        try:
            if httpx.get(f"{base}/api/health", headers={"Authorization": f"Bearer {token}"}).json()["status"] == "ok":
                break
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline:
            raise RuntimeError("softarm serve did not come up")
        time.sleep(0.2)
    seg = shm.SegmentReader(name, writable=False)
    if steady is not None:  # the loop's statistics are its steady state's, from STARTUP_S of its time
        row = seg.latest()
        steady(max(0.0, STARTUP_S - (float(row[0]) if row is not None else 0.0)))
    fast_ws = ws_url.replace(f"rate_hz={rate_hz}", "rate_hz=500")  # the fastest client: latency, not frame rate
    put, gain = asyncio.run(_gain_latency(base, token, fast_ws, gain_changes))
    before = seg.read_stats()

    async def load() -> list[dict[str, Any]]:
        outs: list[dict[str, Any]] = [{} for _ in range(clients)]
        await asyncio.gather(*(_client(ws_url, seconds, seg, o) for o in outs))
        return outs

    outs = asyncio.run(load())
    after = seg.read_stats()
    state = seg.read_state()
    trip = None if state["fault"] == 0.0 else seg.info["faults"].get(str(int(state["fault"])), "fault")
    seg.close()
    expected = seconds * rate_hz
    ages = [a for o in outs for a in o["ages_ms"]]
    return {
        "gain_change_ms": {"p50": _pct(gain, 50), "p99": _pct(gain, 99), "max": max(gain)},
        "gain_put_ms": {"p50": _pct(put, 50), "p99": _pct(put, 99), "max": max(put)},
        "clients": clients,
        "rate_hz": rate_hz,
        "frames_fraction_min": min(o["frames"] for o in outs) / expected,
        "frames_fraction_median": float(np.median([o["frames"] for o in outs])) / expected,
        "latency_ms": {"p50": _pct(ages, 50), "p95": _pct(ages, 95), "max": max(ages) if ages else float("nan")},
        "loop": {k: after[k] for k in LOOP_FIGURES}
        | {"overruns_during": _count_between(before, after, "overruns"),
           "missed_outer_during": _count_between(before, after, "missed_outer"),
           "ticks_during": after["ticks"] - before["ticks"]},
        "trip": trip,
    }  # fmt: skip
