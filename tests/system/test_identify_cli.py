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


def test_a_hidden_rig_reaches_the_emulator_and_the_sim_driver_only(tmp_path, monkeypatch, capsys) -> None:
    """--plant-file/--plant set the simulated rig behind the UDP protocol (and the sim driver's);
    the controller-side model is not told (it stays the paper's unless --model says otherwise)."""
    from drivers.testbed import emulator

    rig = tmp_path / "rig.json"
    rig.write_text(json.dumps({"A": -18000.0, "B": 210.0, "J": 0.0105}))
    seen: dict[str, object] = {}
    monkeypatch.setattr(emulator, "serve", lambda args, plant=None: seen.setdefault("plant", plant) and 0)
    assert main(["emulate-testbed", "--plant-file", str(rig), "--plant", "T_C=0.22", "--port", "0"]) == 0
    plant = seen["plant"]
    assert (plant.A, plant.B, plant.J, plant.T_C) == (-18000.0, 210.0, 0.0105, 0.22)

    from app.rt import control_main

    monkeypatch.setattr(control_main, "run", lambda args: seen.setdefault("control", args.plant_params) and 0)
    assert main(["control", "--driver", "sim", "--plant-file", str(rig), "--name", "ident-test-x"]) == 0
    assert seen["control"].B == 210.0
    assert control_main.make_driver("sim", plant=seen["control"]).params.B == 210.0


@pytest.mark.parametrize(
    ("content", "argv", "named"),
    [
        ("[1, 2]", [], "holds a JSON list"),
        ('{"A": NaN}', [], "not a JSON object"),
        ('{"A": 5}', [], "A: Input should be less than 0"),
        ('{"frob": 1}', [], "frob: unknown key"),
        ("{}", ["--driver", "mock"], "only the simulator"),
    ],
)
def test_a_bad_rig_file_is_one_line_exit_2(tmp_path, capsys, content, argv, named) -> None:
    rig = tmp_path / "rig.json"
    rig.write_text(content)
    for command in (["emulate-testbed"], ["control", *argv]) if not argv else (["control", *argv],):
        assert main([*command, "--plant-file", str(rig)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and named in err, err


def test_identify_save_writes_a_profile_that_analyze_and_experiment_take(recorded, capsys) -> None:
    """--save: a versioned profile on disk, listed; --calibration puts its model in force."""
    root, ids = recorded
    assert main(["identify", ids["pcu"], ids["ms"], "--validation", ids["val"], "--save", "--rig", "lab-2",
                 "--no-png", "--json", "--data-dir", str(root)]) == 0  # fmt: skip
    doc = json.loads(capsys.readouterr().out)
    pid = doc["profile_id"]
    path = root / "calibrations" / f"{pid}.json"
    profile = json.loads(path.read_text())
    assert profile["rig"] == "lab-2" and profile["runs"] == [ids["pcu"], ids["ms"]]
    assert profile["model"]["B"] == pytest.approx(doc["params"]["B"]["value"])
    assert profile["params"]["T_C"]["ci95"] is not None and profile["software_version"]
    assert main(["calibrations", "list", "--json", "--data-dir", str(root)]) == 0
    listed = json.loads(capsys.readouterr().out)["calibrations"]
    assert pid in [p["id"] for p in listed]
    assert main(["analyze", "--calibration", pid, "--json", "--data-dir", str(root)]) == 0
    analysis = json.loads(capsys.readouterr().out)
    assert analysis["model"]["B"] == pytest.approx(profile["model"]["B"])
    assert analysis["K_J"] == pytest.approx(-RIG.B / (RIG.A * RIG.r), rel=0.05)
    assert main(["experiment", "step", "--calibration", pid, "--no-save", "--json", "--data-dir", str(root)]) == 0
    capsys.readouterr()


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["analyze", "--calibration", "nope"], "--calibration: no profile 'nope'"),
        (["analyze", "--calibration", "../x"], "--calibration"),
        (["experiment", "step", "--calibration", "nope"], "--calibration"),
        (["calibrations", "show", "nope"], "ID: no profile"),
        (["identify", "{ms}", "--save", "--rig", "bad name"], "--rig"),
    ],
)
def test_bad_calibration_input_is_one_line_exit_2(recorded, capsys, argv, named) -> None:
    root, ids = recorded
    before = sorted(p.name for p in root.rglob("*"))
    assert main([*(a.format(**ids) for a in argv), "--data-dir", str(root)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and named in err, err
    assert sorted(p.name for p in root.rglob("*")) == before


def test_a_damaged_profile_is_skipped_in_listings_and_named_when_asked_for(recorded, capsys) -> None:
    root, _ = recorded
    folder = root / "calibrations"
    folder.mkdir(exist_ok=True)
    (folder / "broken.json").write_text('{"id": "broken", "model": {"A": Infinity}}')
    assert main(["calibrations", "list", "--json", "--data-dir", str(root)]) == 0
    assert "broken" not in [p["id"] for p in json.loads(capsys.readouterr().out)["calibrations"]]
    assert main(["calibrations", "show", "broken", "--data-dir", str(root)]) == 2
    assert "cannot be read" in capsys.readouterr().err
    (folder / "broken.json").unlink()


def test_bench_bringup_prints_its_table(monkeypatch, capsys) -> None:
    """The table of `softarm bench bringup` (the bench itself takes minutes: its figures are in the README)."""
    import app.ident.bench as ib

    row = {"step_overshoot_pct": 1.0, "load_overshoot_pct": None, "sine_max_error_rad": 0.02,
           "sine_max_error_pid_zn_rad": 0.12, "meets_demands": True}  # fmt: skip
    result = {"rigs": [{"rig": 0, "paper_model": {**row, "meets_demands": False}, "calibrated_preset": row,
                        "calibrated": row, "tuned_gains": {}}], "budget": 10}  # fmt: skip
    monkeypatch.setattr(ib, "bench_bringup", lambda *a, **k: result)
    assert main(["bench", "bringup", "--rigs", "1"]) == 0
    out = capsys.readouterr().out
    assert "no | yes | yes" in out and "—" in out and "(0.0400)" in out


@pytest.mark.parametrize(
    ("item", "named"),
    [("nosuch=0.02", "--added-inertia"), ("{ms}=abc", "--added-inertia {ms}"), ("{ms}=-1", "> 0"),
     ("{ms}=nan", "> 0"), ("{ms}", "RUN_ID=KGM2")],
)  # fmt: skip
def test_bad_added_inertia_is_one_line_exit_2(recorded, capsys, item, named) -> None:
    root, ids = recorded
    assert (
        main(["identify", ids["ms"], "--added-inertia", item.format(**ids), "--no-png", "--data-dir", str(root)]) == 2
    )
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and named.format(**ids) in err, err


def test_a_profile_is_drawn_against_its_runs_as_identify_judged_it(recorded, capsys, tmp_path) -> None:
    """The saved profile's model, simulated again on its runs, gives identify's fit % (one model
    response); `calibrations show --png` draws it; a run gone from the catalog is named, not fatal."""
    from app.ident.profiles import load_profile, new_profile, save_profile
    from app.ident.response import fit_table, profile_curves

    root, ids = recorded
    assert main(["identify", ids["pcu"], ids["ms"], "--validation", ids["val"], "--save", "--no-png", "--json",
                 "--data-dir", str(root)]) == 0  # fmt: skip
    pid = json.loads(capsys.readouterr().out)["profile_id"]
    profile = load_profile(root, pid)
    curves, missing = profile_curves(root, profile)
    assert missing == [] and [(c["run_id"], c["role"]) for c in curves] == [
        (ids["pcu"], "fit"), (ids["ms"], "fit"), (ids["val"], "validation")]  # fmt: skip
    for role, table in (("fit", profile.fit_pct), ("validation", profile.validation_fit_pct)):
        again = fit_table([c for c in curves if c["role"] == role])
        assert again == pytest.approx(table, abs=1e-6), role
    png = tmp_path / "fit.png"
    assert main(["calibrations", "show", pid, "--png", str(png), "--json", "--data-dir", str(root)]) == 0
    assert json.loads(capsys.readouterr().out)["id"] == pid and png.stat().st_size > 10_000
    # the same file again: refused, untouched; a profile whose run is gone: drawn from the rest, named
    assert main(["calibrations", "show", pid, "--png", str(png), "--data-dir", str(root)]) == 2
    assert "--png" in capsys.readouterr().err
    gone = new_profile({**profile.model_dump(), "runs": [ids["ms"], "20250101T000000Z-00000001"]}, profile.model)
    save_profile(root, gone)
    curves, missing = profile_curves(root, gone)
    assert [c["run_id"] for c in curves] == [ids["ms"], ids["val"]]
    assert len(missing) == 1 and "20250101T000000Z-00000001" in missing[0]
    assert main(["calibrations", "show", gone.id, "--png", str(tmp_path / "gone.png"), "--data-dir", str(root)]) == 0
    assert "warning: RUN_ID: no run '20250101T000000Z-00000001'" in capsys.readouterr().err
    (root / "calibrations" / f"{gone.id}.json").unlink()
    (root / "calibrations" / f"{pid}.json").unlink()


def test_bench_adaptive_judges_both_laws_on_the_targets(capsys) -> None:
    """`softarm bench adaptive` on the nominal scenarios (spread 0) and the drift: both laws meet
    every target on the nominal actuator; through the drift both step rise times miss (the fixed
    law's by far) and the sines meet theirs (the 10 scenarios take 15 s: figures in the README)."""
    assert main(["bench", "adaptive", "--spread", "0", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    drift = "J=0.0085 B −20 % over 60 s"
    assert [(r["scenario"], r["plan"]) for r in doc["rows"]] == [
        ("J=0.0085 nominal", "step"), ("J=0.0085 nominal", "sine"), ("J=0.036 nominal", "step"),
        ("J=0.036 nominal", "sine"), (drift, "step"), (drift, "sine")]  # fmt: skip
    assert all(r[law]["met"] for r in doc["rows"][:4] for law in ("pi-mbpi", "pi-mbpi-adaptive"))
    step, drift_step, drift_sine = doc["rows"][0], doc["rows"][4], doc["rows"][5]
    assert step["pi-mbpi"]["rise_bound_s"] == pytest.approx(1.2 * step["pi-mbpi"]["rise_time_s"])
    fixed, adaptive = drift_step["pi-mbpi"], drift_step["pi-mbpi-adaptive"]
    assert adaptive["overshoot_pct"] < 10.0 and adaptive["rise_time_s"] < 0.5 * fixed["rise_time_s"]
    assert drift_sine["pi-mbpi-adaptive"]["max_abs_error_rad"] < drift_sine["pi-mbpi"]["max_abs_error_rad"]
    assert doc["cases"] == 6 and doc["met"]["pi-mbpi-adaptive"] >= doc["met"]["pi-mbpi"]
    assert main(["bench", "adaptive", "--spread", "0"]) == 0
    assert "pi-mbpi-adaptive: " in capsys.readouterr().out
    assert main(["bench", "adaptive", "--spread", "0.6"]) == 2
    assert "--spread" in capsys.readouterr().err
