"""Compile options for every numba function in softarm, a cache that cannot go stale, and numba
loaded only by a process that runs compiled code.

numba's `cache=True` checks only the stamp of the file that defines a function, not the
files of the functions it calls: after an edit of the control laws, the headless engine's
cached machine code would silently run the old laws. So the cache lives in a directory
named by a hash of every compiled module's source; any edit compiles afresh.

Importing numba costs a process about 0.2 s, and most processes never call compiled code (the
CLI parsing its options, a usage error, the API server's routes): `jit` defers. A function it
decorates is a `Deferred` until the process first calls one of them; then `load()` imports numba,
makes every deferred function a dispatcher, and puts the dispatcher in place of the `Deferred` in
every module that names it, so that compiled code calling compiled code finds dispatchers (numba
resolves a callee by its module's global when it compiles the caller). From then on `jit` is
numba's own decorator.
"""

from __future__ import annotations

import functools
import hashlib
import os
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

_ROOT = Path(__file__).resolve().parent.parent
_COMPILED_MODULES = (
    "drivers/sim/plant.py",
    "drivers/sim/params.py",
    "drivers/protocol.py",
    "drivers/params.py",
    "app/control/compiled.py",
    "app/control/_adapt.py",
    "app/control/layout.py",
    "app/experiments/_engine.py",
    "app/control/frames.py",
    "app/experiments/program.py",
    "app/rt/timing.py",
    "app/rt/safety.py",
    "app/rt/core.py",
    "drivers/native.py",
    "drivers/testbed/protocol.py",
    "drivers/testbed/link.py",
    "app/rt/fastloop.py",
    "app/rt/shm/ring.py",
    "app/rt/shm/layout.py",
    "app/channels.py",
    "app/ident/joint.py",
)
_PACKAGES = ("app.", "drivers.", "backend.", "tests.")
"""Whose modules may name a compiled function (and get the dispatcher in its place)."""


def _source_hash(version: str) -> str:
    h = hashlib.sha256(version.encode())
    for rel in _COMPILED_MODULES:
        path = _ROOT / rel
        if path.exists():
            h.update(rel.encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _cache_dir(version: str) -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "softarm" / "numba" / _source_hash(version)


class Deferred:
    """A compiled function before numba is loaded: its first call (or a look at what numba would
    tell of it, e.g. `.signatures`) loads numba for every deferred function at once."""

    def __init__(self, fn: Callable[..., Any]) -> None:
        self.py_func = fn
        self.dispatcher: Any = None  # set by load(), after every module's name is rebound
        functools.update_wrapper(self, fn)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if self.dispatcher is None:
            load()
        return self.dispatcher(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_") or name == "dispatcher":  # copy, pickle, probes of tools: not numba's
            raise AttributeError(name)
        if self.dispatcher is None:
            load()
        return getattr(self.dispatcher, name)

    def __reduce__(self) -> tuple[Callable[[str, str], Any], tuple[str, str]]:
        return _by_name, (self.py_func.__module__, self.py_func.__qualname__)  # what the module names now

    def __repr__(self) -> str:
        return f"<deferred compiled function {self.py_func.__module__}.{self.py_func.__qualname__}>"


def _by_name(module: str, qualname: str) -> Any:
    """A compiled function by its module and name (a pickled Deferred, unpickled)."""
    import importlib

    return getattr(importlib.import_module(module), qualname)


_DEFERRED: list[Deferred] = []
_LOCK = threading.Lock()
_numba_jit: Callable[[Callable[..., Any]], Any] | None = None


def load() -> None:
    """Import numba (its cache in the source-hashed directory) and compile-on-call every function
    deferred so far, each module's name for it rebound to its dispatcher."""
    global _numba_jit
    with _LOCK:
        if _numba_jit is not None:
            return
        import numba

        if "NUMBA_CACHE_DIR" not in os.environ:
            numba.config.CACHE_DIR = str(_cache_dir(numba.__version__))  # type: ignore[attr-defined]
        real = numba.njit(cache=True, nogil=True, error_model="numpy")
        made = {id(d): real(d.py_func) for d in _DEFERRED}
        for name, module in list(sys.modules.items()):
            if not name.startswith(_PACKAGES):
                continue
            space = getattr(module, "__dict__", None)
            if space is None:
                continue
            for key, value in list(space.items()):
                if isinstance(value, Deferred):
                    space[key] = made[id(value)]
        # Last: a thread that finds its function's dispatcher set finds every name rebound too.
        for d in _DEFERRED:
            d.dispatcher = made[id(d)]
        _DEFERRED.clear()
        _numba_jit = real


def jit(fn: Callable[..., Any]) -> Any:
    """The decorator for softarm's compiled functions: cached, GIL-free, numpy error model; numba
    itself loaded at the first call of any of them."""
    with _LOCK:  # not while load() runs: a function deferred then would be left out
        if _numba_jit is not None:
            return _numba_jit(fn)
        deferred = Deferred(fn)
        _DEFERRED.append(deferred)
        return deferred
