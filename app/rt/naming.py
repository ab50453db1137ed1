"""A shared-memory segment's name: the one rule every interface checks, light to import.

The CLI checks `--name` and `--segment` while it parses, so this module imports neither numpy
nor the segment itself (app.rt.shm re-exports these names).
"""

from __future__ import annotations

import re
from pathlib import Path

from app.errors import UsageError, safe_echo

SHM_DIR = Path("/dev/shm")
DEFAULT_NAME = "softarm"
SEGMENT_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]{0,99}")
SEGMENT_RULE = "a plain file name of 1–100 letters, digits, '.', '_' or '-', not starting with '.'"


def check_segment_name(name: str, field: str = "name") -> str:
    """A segment's name, checked against THE rule (SEGMENT_RULE); UsageError naming `field` otherwise.

    No path and no leading dot: a name never reaches beside the segments (the lock directory
    .softarm-locks, a mailbox's .<name>.lock), whoever passes it (the CLI, a setting, a client).
    """
    if not isinstance(name, str) or not SEGMENT_NAME.fullmatch(name):
        got = safe_echo(name)
        raise UsageError(f"{field}: {SEGMENT_RULE}" + (f" (got {got})" if got is not None else ""))
    return name


def segment_path(name: str = DEFAULT_NAME) -> Path:
    """Where the segment's file lives (/dev/shm/<name>); UsageError (a ValueError) for a name against the rule."""
    return SHM_DIR / check_segment_name(name)
