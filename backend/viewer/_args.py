"""The viewer's command-line options, without importing viser (so `softarm --help` stays fast).

One definition for `python -m backend.viewer` and `softarm viewer`.
"""

from __future__ import annotations

import argparse

from app.rt.naming import DEFAULT_NAME

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080
DEFAULT_RATE_HZ = 30.0


def add_viewer_arguments(p: argparse.ArgumentParser, verbose: bool = True) -> None:
    """The viewer's options on p (verbose=False where the parent parser has its own -v)."""
    p.add_argument("--segment", "--name", default=DEFAULT_NAME, help="shared-memory segment (in /dev/shm)")
    p.add_argument("--host", default=DEFAULT_HOST, help="listen address (default: localhost only)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="viser's port (0: any free one)")
    p.add_argument("--api-url", default=None, help="API server for an audited E-STOP, e.g. http://127.0.0.1:8000")
    p.add_argument("--token", default=None, help="API access token (default: $SOFTARM_TOKEN)")
    p.add_argument("--rate-hz", type=float, default=DEFAULT_RATE_HZ, help="view updates per second")
    if verbose:
        p.add_argument("-v", "--verbose", action="store_true", help="debug logging (the achieved rate every 5 s)")
