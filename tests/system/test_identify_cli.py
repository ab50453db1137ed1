"""`softarm identify` as a user runs it: identification runs recorded, fitted, judged, plotted;
bad input one line, exit 2, nothing written."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from app.experiments.plans import MultisinePlan, PcuStepsPlan, StepPlan
from app.experiments.service import run_experiment
from backend.cli import main
from drivers.sim.params import PlantParams
from tests.system.procs import SOFTARM

pytestmark = pytest.mark.system

RIG = PlantParams(A=-19000.0, B=200.0, J=0.011, T_C=0.21, D=0.1)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
    root = tmp_path_factory.mktemp("ident")
    ids = {
        "pcu": run_experiment(PcuStepsPlan(), "off", plant=RIG, seed=1, data_dir=root).run_id,
        "ms": run_experiment(MultisinePlan(duration_s=20.0), "off", plant=RIG, seed=2, data_dir=root).run_id,
        "val": run_experiment(
            MultisinePlan(duration_s=10.0, n_freqs=10), "off", plant=RIG, seed=3, data_dir=root
        ).run_id,
        "step": run_experiment(StepPlan(), "pid", plant=RIG, seed=4, data_dir=root).run_id,
    }
    return root, ids


def test_identify_prints_the_fit_as_one_json_object_and_draws_it(recorded) -> None:
    root, ids = recorded
    png = root / "fit.png"
    out = subprocess.run([SOFTARM, "identify", ids["pcu"], ids["ms"], "--validation", ids["val"], "--json",
                          "--data-dir", str(root), "--png", str(png)],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["runs"] == [ids["pcu"], ids["ms"]] and doc["validation_runs"] == [ids["val"]]
    for name in ("A", "B", "C", "D", "J", "T_C", "K_C"):
        assert set(doc["params"][name]) == {"value", "stderr", "ci95"}
    assert doc["params"]["B"]["value"] == pytest.approx(RIG.B, rel=0.05)
    assert doc["params"]["T_C"]["value"] == pytest.approx(RIG.T_C, rel=0.05)
    assert doc["validation_fit_pct"]["angle_rad"] >= 90.0
    assert isinstance(doc["warnings"], list)
    assert doc["png"] == str(png) and png.stat().st_size > 10_000


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["nosuchrun"], "no run 'nosuchrun'"),
        (["{step}"], "a 'step' run; identify fits"),
        (["{ms}", "--validation", "{ms}"], "--validation"),
        (["{ms}", "{ms}"], "given twice"),
        (["{ms}", "--model", "J=-1"], "J"),
        (["{ms}", "--png", "{existing}"], "--png"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(recorded, argv, named, capsys, tmp_path) -> None:
    root, ids = recorded
    existing = tmp_path / "taken.png"
    existing.write_bytes(b"x")
    before = sorted(p.name for p in root.rglob("*"))
    args = [a.format(existing=existing, **ids) for a in argv]
    assert main(["identify", *args, "--data-dir", str(root)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and named in err and "Traceback" not in err
    assert sorted(p.name for p in root.rglob("*")) == before
    assert existing.read_bytes() == b"x"


def test_a_directory_without_runs_is_refused(tmp_path, capsys) -> None:
    assert main(["identify", "x", "--data-dir", str(tmp_path)]) == 2
    assert "no catalog" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
