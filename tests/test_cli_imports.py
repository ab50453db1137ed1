"""The command line imports what a command uses: parsing loads no compiler, no array or model
library, no file format, no server."""

from __future__ import annotations

import subprocess
import sys

HEAVY = ("numba", "numpy", "pydantic", "rich", "h5py", "pydantic_settings", "scipy", "control", "fastapi", "uvicorn",
         "viser")  # fmt: skip

PARSE_ONLY = f"""
import sys
from backend.cli import build_parser
build_parser()
print(" ".join(m for m in {HEAVY!r} if m in sys.modules) or "none")
"""

DEFERRED = """
import sys
from app.experiments import _engine
from app.experiments.plans import StepPlan
from app.experiments.runner import simulate_plan
import pickle
assert "numba" not in sys.modules and type(_engine.simulate).__name__ == "Deferred"
assert pickle.loads(pickle.dumps(_engine.simulate)) is _engine.simulate  # by name, as numba's are
assert not hasattr(_engine.simulate, "_pytestfixturefunction") and "numba" not in sys.modules  # a tool's probe
result = simulate_plan(StepPlan(duration_s=0.05), "pi-mbpi")  # the first call loads numba for every function
print("numba" in sys.modules, type(_engine.simulate).__name__, result.data.shape[0] > 0)
"""


def _run(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_building_the_parser_loads_none_of_the_heavy_libraries() -> None:
    """`--help` and a usage error cost what parsing costs: numba (0.2 s), numpy (0.1 s), pydantic
    and the models (0.15 s), rich (0.03 s), h5py (0.09 s), the settings' loader and the server are
    imported by the commands that use them; the parser takes its names from app.names."""
    assert _run(PARSE_ONLY) == "none"


def test_a_compiled_function_loads_numba_at_its_first_call_and_its_callers_find_dispatchers() -> None:
    """Until then it is a Deferred; the first call makes every one a dispatcher, in every module
    that names it (compiled callers resolve their callees by module global)."""
    assert _run(DEFERRED) == "True CPUDispatcher True"
