"""Compile options for every numba function in softarm, and a cache that cannot go stale.

numba's `cache=True` checks only the stamp of the file that defines a function, not the
files of the functions it calls: after an edit of the control laws, the headless engine's
cached machine code would silently run the old laws. So the cache lives in a directory
named by a hash of every compiled module's source; any edit compiles afresh.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba

_ROOT = Path(__file__).resolve().parent.parent
_COMPILED_MODULES = (
    "drivers/sim/_plant.py",
    "drivers/sim/params.py",
    "drivers/protocol.py",
    "drivers/params.py",
    "app/control/_laws.py",
    "app/control/_adapt.py",
    "app/control/layout.py",
    "app/experiments/_engine.py",
    "app/control/_io.py",
    "app/experiments/program.py",
    "app/rt/timing.py",
    "app/rt/safety.py",
    "app/rt/core.py",
    "drivers/_native.py",
    "drivers/testbed/protocol.py",
    "drivers/testbed/_link.py",
    "app/rt/fastloop.py",
    "app/rt/ring.py",
    "app/rt/shm.py",
    "app/channels.py",
    "app/ident/joint.py",
)


def _source_hash() -> str:
    h = hashlib.sha256(numba.__version__.encode())
    for rel in _COMPILED_MODULES:
        path = _ROOT / rel
        if path.exists():
            h.update(rel.encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _cache_dir() -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "softarm" / "numba" / _source_hash()


if "NUMBA_CACHE_DIR" not in os.environ:
    numba.config.CACHE_DIR = str(_cache_dir())  # type: ignore[attr-defined]

jit = numba.njit(cache=True, nogil=True, error_model="numpy")
"""The decorator for softarm's compiled functions: cached, GIL-free, numpy error model."""
