"""What the API server loads when it starts: not python-control and its matplotlib (2.5 s of every
start, before: the bring-up waits for the server), which load on the first analysis instead."""

from __future__ import annotations

import subprocess
import sys

CHECK = """
import sys
import backend.main
heavy = sorted(m for m in ("control", "matplotlib", "matplotlib.pyplot") if m in sys.modules)
print(",".join(heavy) or "none")
from app.analysis import identify
from drivers.params import JointParams
identify(JointParams())  # the first analysis loads it
print("control" in sys.modules)
"""


def test_the_server_starts_without_python_control_and_loads_it_on_first_use() -> None:
    out = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True, timeout=120)
    assert out.stdout.split() == ["none", "True"], out.stderr
