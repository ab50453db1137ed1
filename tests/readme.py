"""The README as the tests that hold it to the code read it: its text, and its shell blocks' lines."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def shell_lines() -> list[str]:
    """Every line of the README's ```sh and ```bash blocks, stripped, in order."""
    blocks = re.findall(r"```(?:sh|bash)\n(.*?)```", README.read_text(encoding="utf-8"), re.S)
    return [line.strip() for b in blocks for line in b.splitlines()]
