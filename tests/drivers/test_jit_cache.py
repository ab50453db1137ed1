"""numba's cache may never serve stale machine code: every compiled module is in its key."""

from __future__ import annotations

import re
from pathlib import Path

from drivers import jit as _jit

ROOT = Path(__file__).resolve().parents[2]


def test_every_module_with_compiled_functions_is_in_the_cache_key() -> None:
    """A module defining @jit functions but left out of the key would, once edited, run its old
    machine code from the cache inside any compiled caller (the cache checks only the caller's
    own file): a new compiled module must join _COMPILED_MODULES."""
    compiled = {
        str(path.relative_to(ROOT))
        for folder in ("app", "drivers")
        for path in (ROOT / folder).rglob("*.py")
        if re.search(r"^@jit\b", path.read_text(encoding="utf-8"), flags=re.MULTILINE)
    }
    assert compiled and compiled <= set(_jit._COMPILED_MODULES), sorted(compiled - set(_jit._COMPILED_MODULES))
