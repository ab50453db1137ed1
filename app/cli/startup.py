"""`softarm bench cli`: how long the command line takes, as a script runs it (a process each time).

Each command runs `repeats` times as a fresh process; the figure is the median wall time, beside
the interpreter's own start (`python -c pass`) measured in the same run. `tree` runs another
checkout's code with this Python (its directory first on the path): the code before a change
beside the code after it, in one run.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ENTRY = "import sys; from backend.cli import main; sys.exit(main())"
"""What the `softarm` script runs (its console entry point)."""

CASES: tuple[tuple[str, tuple[str, ...], float | None], ...] = (
    ("python -c pass", (), None),
    ("softarm --help", ("--help",), 0.3),
    ("a usage error", ("experiment", "step", "--duration", "nan"), 0.3),
    ("a refused gain", ("experiment", "step", "--set", "Kp_pos=-1"), 0.3),
    ("experiment sine (10 s, saved)", ("experiment", "sine", "--json"), 1.0),
)
"""(what, the command's arguments, the target in seconds): the issue's goals, warm."""


def _time(argv: list[str], cwd: Path, env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(argv, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
    return time.perf_counter() - t0


def bench_cli(repeats: int = 7, tree: Path | None = None, progress: Callable[[], None] | None = None) -> dict[str, Any]:
    """The median wall time of each case (s), with its target; the first run of each is a warm-up
    (the page cache and numba's cache loaded), not counted."""
    root = (tree or Path(__file__).resolve().parents[2]).resolve()
    rows = []
    with tempfile.TemporaryDirectory(prefix="softarm-bench-cli-") as data:
        env = {**os.environ, "PYTHONPATH": str(root), "SOFTARM_DATA_DIR": data}
        for what, args, target in CASES:
            argv = [sys.executable, "-c", "pass"] if not args else [sys.executable, "-c", ENTRY, *args]
            _time(argv, root, env)
            walls = []
            for _ in range(repeats):
                walls.append(_time(argv, root, env))
                if progress is not None:
                    progress()
            rows.append({"case": what, "argv": list(args), "median_s": statistics.median(walls),
                         "min_s": min(walls), "target_s": target})  # fmt: skip
    return {"tree": str(root), "repeats": repeats, "cases": rows}
