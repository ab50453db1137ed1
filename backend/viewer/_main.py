"""The viewer process: a viser server drawing the testbed from shared memory at a fixed rate.

`python -m backend.viewer --segment NAME --host 127.0.0.1 --port 8080 [--api-url URL --token T]`.
It listens on localhost only by default; the API server proxies it (backend/routers/viewer_proxy.py)
behind its token. A control process that stops shows as down, and the view reattaches to
the next one on the same segment by itself.
"""

from __future__ import annotations

import argparse
import functools
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence

import viser

from app.rt import lifeline, shm
from backend.viewer._args import DEFAULT_HOST, DEFAULT_PORT, DEFAULT_RATE_HZ, add_viewer_arguments
from backend.viewer._estop import send_estop
from backend.viewer._replay import ReplayFollower
from backend.viewer._source import SegmentSource, Snapshot
from backend.viewer._view import TestbedView

log = logging.getLogger(__name__)

RATE_REPORT_S = 5.0


class PortBusyError(RuntimeError):
    """viser could not bind the requested port (it would silently take the next free one)."""


def run_viewer(
    segment: str = shm.DEFAULT_NAME,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    api_url: str | None = None,
    token: str | None = None,
    rate_hz: float = DEFAULT_RATE_HZ,
    stop: threading.Event | None = None,
    on_ready: Callable[[int], None] | None = None,
) -> None:
    """Serve the 3D view of segment `segment` until `stop` is set (or forever).

    Args:
        segment: shared-memory segment of the control process (/dev/shm/<segment>).
        host: address viser listens on; keep it on localhost and reach it through the proxy.
        port: viser's port; 0 picks a free one. A busy port raises PortBusyError (viser itself
            would move to the next free port, where the proxy would not find it).
        api_url: the API server; the E-STOP button posts to {api_url}/api/estop (audited), and the
            view follows its replay transport (/api/viewer/replay).
        token: the API server's access token (Bearer), with api_url.
        rate_hz: view updates per second (30–60 is smooth; the loop's 2 kHz is never needed).
        stop: set it to stop the viewer (from another thread or a signal handler).
        on_ready: called with the bound port once the server is up.
    """
    if not 1.0 <= rate_hz <= 120.0:
        raise ValueError(f"rate_hz: within 1–120 Hz (got {rate_hz})")
    stop = stop if stop is not None else threading.Event()
    server = viser.ViserServer(host=host, port=port, verbose=False)
    bound = server.get_port()
    if port != 0 and bound != port:
        server.stop()
        raise PortBusyError(f"port {port} on {host} is busy (viser would have moved to {bound})")
    source = SegmentSource(segment)
    replay = ReplayFollower(api_url, token).start() if api_url else None
    try:
        view = TestbedView(server, functools.partial(send_estop, segment, api_url, token))
        log.info("3D view of /dev/shm/%s at http://%s:%d (%.0f Hz)", segment, host, bound, rate_hz)
        if on_ready is not None:
            on_ready(bound)
        _loop(view, functools.partial(_frame, source, replay), rate_hz, stop)
    finally:
        if replay is not None:
            replay.close()
        source.close()
        server.stop()
        log.info("viewer stopped")


def _frame(source: SegmentSource, replay: ReplayFollower | None) -> Snapshot:
    """What to draw now: the replayed run's frame while the API server's transport says so, else
    live; live whatever the transport says when the control process is down or tripped."""
    live = source.poll()
    if replay is None or live.status != "live" or (live.state or {}).get("fault", 0.0):
        return live
    frame = replay.frame(live.info)
    return frame if frame is not None else live


def _loop(view: TestbedView, frame: Callable[[], Snapshot], rate_hz: float, stop: threading.Event) -> None:
    """Fixed-rate updates (absolute deadlines, no drift); reports the achieved rate every few seconds."""
    period_s = 1.0 / rate_hz
    next_s = time.monotonic()
    frames, window_start_s = 0, next_s
    rate: float | None = None
    busy_s = 0.0
    last_error = ""
    while not stop.is_set():
        t0 = time.monotonic()
        try:
            view.update(frame(), rate)
        except Exception as exc:  # one bad frame must not take the view down; say so once per kind
            if repr(exc) != last_error:
                last_error = repr(exc)
                log.exception("view update failed (the view keeps going)")
        busy_s += time.monotonic() - t0
        frames += 1
        now = time.monotonic()
        if now - window_start_s >= RATE_REPORT_S:
            rate = frames / (now - window_start_s)
            log.debug("view rate %.1f Hz (update %.2f ms per frame)", rate, 1e3 * busy_s / frames)
            frames, window_start_s, busy_s = 0, now, 0.0
        next_s += period_s
        if next_s < now:  # fell behind (a stalled machine): skip, do not burst
            next_s = now + period_s
        stop.wait(next_s - now)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m backend.viewer", description=__doc__.splitlines()[0])
    add_viewer_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry; SIGTERM and SIGINT stop it cleanly."""
    return run_args(build_parser().parse_args(argv))


def run_args(args: argparse.Namespace) -> int:
    """Run the viewer for parsed options (`softarm viewer` parses them with its own parser)."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("websockets").setLevel(logging.WARNING)  # viser's server logs every connection
    if args.verbose:
        logging.getLogger("backend").setLevel(logging.DEBUG)
    token = args.token or os.environ.get("SOFTARM_TOKEN") or None
    if args.api_url and not token:
        log.warning("--api-url without a token: the API server will refuse the e-stop (then it goes direct)")
    stop = threading.Event()

    def _stop(signum: int, _frame: object) -> None:
        log.info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    lifeline.watch()  # started by `softarm run`: stop when the supervisor dies
    try:
        run_viewer(args.segment, args.host, args.port, args.api_url, token, args.rate_hz, stop)
    except (PortBusyError, ValueError) as exc:
        log.error("%s", exc)
        return 2
    return 0
