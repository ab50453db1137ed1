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


SERVING = """
import sys, tempfile
from fastapi.testclient import TestClient
from app.experiments import program
from app.settings import load_settings
from backend.main import create_app
print(type(program.reference_table).__name__)  # deferred: nothing compiled is loaded yet
settings = load_settings(data_dir=tempfile.mkdtemp(), segment="softarm-startup-absent")
with TestClient(create_app(settings)):
    print(type(program.reference_table).__name__, bool(program.reference_table.signatures))
"""


def test_the_server_loads_the_compiled_plans_before_it_serves() -> None:
    """A multisine's validation draws its reference in compiled code: loaded at start-up (numba
    and its cache, 0.5–3 s), not by the first request that checks one, on the event loop (a
    calibration sequence's start once waited 5 s for it in the panel's test)."""
    out = subprocess.run([sys.executable, "-c", SERVING], capture_output=True, text=True, timeout=300)
    assert out.stdout.split() == ["Deferred", "CPUDispatcher", "True"], out.stderr
