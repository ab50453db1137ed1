"""Sweeps and robustness maps: axes, points, the executors (local pool and Dask), files, catalog."""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

from app.experiments.catalog import Catalog
from app.studies.choices import MAX_POINTS, parse_executor
from app.studies.evaluate import Study, evaluate
from app.studies.executors import check_executor, run_points
from app.studies.points import Axis, grid_points, parse_axis, points_from, random_points
from app.studies.robustness import plot_map, robustness_map
from app.studies.sweep import check_metric, columns, run_sweep, validate
from tests.system.procs import SOFTARM

SHORT_SINE = {"kind": "sine", "duration_s": 2.0}


def test_axes_parse_ranges_and_lists_and_name_bad_keys() -> None:
    assert parse_axis("Kp_pos=1:2:3", "pi-mbpi") == Axis("Kp_pos", (1.0, 1.5, 2.0), (1.0, 2.0))
    assert parse_axis("J=0.0085,0.036", "pi-mbpi").values == (0.0085, 0.036)
    assert parse_axis("seed=0:4:5", "pid-zn").values == (0.0, 1.0, 2.0, 3.0, 4.0)
    with pytest.raises(ValueError, match="unknown key 'Kp_pos' for pid-zn; allowed: Kp, Ki, Kd"):
        parse_axis("Kp_pos=1:2:3", "pid-zn")
    with pytest.raises(ValueError, match="expected KEY=START:STOP:N"):
        parse_axis("Kp=1:2", "pid-zn")
    with pytest.raises(ValueError, match="N must lie within"):
        parse_axis("Kp=1:2:0", "pid-zn")


def test_grid_is_every_combination_and_random_stays_within_the_ranges() -> None:
    a, b = Axis("Kp_pos", (1.0, 2.0)), Axis("J", (0.01, 0.02, 0.03))
    pts = grid_points([a, b])
    assert len(pts) == 6 and pts[0] == {"Kp_pos": 1.0, "J": 0.01} and pts[1] == {"Kp_pos": 1.0, "J": 0.02}
    with pytest.raises(ValueError, match="given twice"):
        grid_points([a, a])
    r = random_points([a, b], 50, seed=3)
    assert len(r) == 50 and all(1.0 <= p["Kp_pos"] <= 2.0 and 0.01 <= p["J"] <= 0.03 for p in r)
    assert r == random_points([a, b], 50, seed=3) and r != random_points([a, b], 50, seed=4)


def test_random_samples_span_the_range_given_even_with_one_grid_value() -> None:
    """The README's `--grid Kp_pos=6:18:1 --grid Ki_tau=5:30:1 --random 2000` once gave 2000 copies
    of one point: N = 1 is a grid of START alone, but the range START to STOP for random samples."""
    pts = points_from(["Kp_pos=6:18:1", "Ki_tau=5:30:1"], "pi-mbpi", random=200, seed=1)
    kp = [p["Kp_pos"] for p in pts]
    ki = [p["Ki_tau"] for p in pts]
    assert 6.0 <= min(kp) < 7.0 and 17.0 < max(kp) <= 18.0 and 5.0 <= min(ki) < 6.5 and 28.5 < max(ki) <= 30.0
    assert points_from(["Kp_pos=6:18:1"], "pi-mbpi") == [{"Kp_pos": 6.0}]  # the grid: one point


def test_the_one_sweep_validation_refuses_what_no_interface_may_run() -> None:
    """app.studies.sweep.validate, as `softarm sweep`, `robustness` and POST /api/sweeps call it."""
    study = Study("pi-mbpi", SHORT_SINE)
    validate(study, [{"Kp_pos": 10.0}], "local")
    with pytest.raises(ValueError, match=r"^plan.kind: 'critical-gain' is not a plan a study point runs; allowed: "):
        validate(Study("p-only", {"kind": "critical-gain"}), [{"Kp": 1.0}])
    for bad in ("dask://h:99999", "dask://h:0", "dask://h:", "dask://:8786", "spark", "dask://h:80/x"):
        with pytest.raises(ValueError, match=r"^executor: local, or dask://HOST:PORT .*PORT 1–65535"):
            validate(study, [{}], bad)
    assert parse_executor("local") is None and parse_executor("dask://h:65535") == "tcp://h:65535"
    with pytest.raises(ValueError, match=f"^grid: 1000000 points; a study has 1 to {MAX_POINTS}"):
        points_from(["Kp_pos=1:2:1000", "J=0.01:0.02:1000"], "pi-mbpi")  # refused before a point is built
    with pytest.raises(ValueError, match=f"^random: {MAX_POINTS + 1} points"):
        points_from(["Kp_pos=1:2:2"], "pi-mbpi", random=MAX_POINTS + 1)
    with pytest.raises(ValueError, match=f"^grid: {MAX_POINTS + 1} points"):
        validate(study, [{}] * (MAX_POINTS + 1))


def test_the_metrics_a_sweep_may_sort_by_come_from_the_table_without_running_a_point() -> None:
    assert check_metric("sine", "phase_lag_deg", "--sort") == "phase_lag_deg"
    assert {"T_T_s", "torque_model_error_rms_nm"} <= set(columns("torque-step"))
    assert "T_T_per_step_s" not in columns("torque-step") and "iae" not in columns("relay")  # lists; no tracking
    with pytest.raises(ValueError, match=r"^--sort: 'T_L_s' is not a metric of a step run; allowed: stable, "):
        check_metric("step", "T_L_s", "--sort")


def test_a_point_changes_the_plant_not_the_model() -> None:
    study = Study("pi-mbpi", SHORT_SINE)
    nominal = evaluate(study, {})
    heavy = evaluate(study, {"J": 0.036})
    loaded = evaluate(study, {"load_kg": 0.8})  # J + 0.8 kg at the bar's arm
    assert heavy["metrics"]["max_abs_error_rad"] != nominal["metrics"]["max_abs_error_rad"]
    assert loaded["metrics"]["max_abs_error_rad"] > nominal["metrics"]["max_abs_error_rad"]
    with pytest.raises(ValueError, match="Kp_pos"):
        evaluate(study, {"Kp_pos": -1.0})


def test_a_local_sweep_writes_its_summary_and_catalog_and_matches_a_serial_run(tmp_path: Path) -> None:
    study = Study("pi-mbpi", SHORT_SINE, analysis=True)
    pts = grid_points([Axis("Kp_pos", (8.0, 12.0, 16.0)), Axis("J", (0.0085, 0.036))])
    serial = run_points(study, pts, "local", workers=1)
    result = run_sweep(study, pts, tmp_path, "local", workers=2)
    assert [r["max_abs_error_rad"] for r in result.rows] == [s["metrics"]["max_abs_error_rad"] for s in serial]
    with (result.directory / "summary.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6 and float(rows[5]["Kp_pos"]) == 16.0 and rows[0]["stable"] == "True"
    assert list(rows[0]) == ["index", "Kp_pos", "J", *columns("sine")]  # the columns --sort may name
    spec = json.loads((result.directory / "sweep.json").read_text())
    assert spec["points"] == 6 and spec["study"]["controller"] == "pi-mbpi"
    with Catalog(tmp_path) as cat:
        points = cat.list(sweep_id=result.sweep_id)
        assert len(points) == 6 and cat.list() == []  # sweep points stay out of the runs list
        assert points[0].meta.gains["Kp_pos"] in (8.0, 12.0, 16.0) and points[0].metrics["iae"] > 0


def test_the_dask_executor_gives_the_local_results(tmp_path: Path) -> None:
    from distributed import LocalCluster

    study = Study("pid-zn", SHORT_SINE)
    pts = grid_points([Axis("Kp", (0.3, 0.4)), Axis("T_C", (0.1, 0.17))])
    local = run_points(study, pts, "local", workers=1)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=logging.WARNING) as cluster:  # fmt: skip
        address = cluster.scheduler_address.removeprefix("tcp://")
        check_executor(f"dask://{address}")  # a scheduler: it says so
        remote = run_points(study, pts, f"dask://{address}")
    assert [r["metrics"] for r in remote] == [r["metrics"] for r in local]
    with pytest.raises(ValueError, match=r"^executor: local, or dask://HOST:PORT.*\(got 'spark'\)"):
        run_points(study, pts, "spark")


def _serve_tcp(answer: bytes | None) -> tuple[socket.socket, threading.Thread]:
    """A TCP port that answers each connection with `answer` (None: an HTTP server that waits for a request)."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()

    def serve() -> None:
        with contextlib.suppress(OSError):
            while True:
                conn, _ = srv.accept()
                if answer is None:  # read what it is sent, answer only a whole HTTP request: none comes
                    conn.recv(65536)
                    time.sleep(3.0)
                else:
                    conn.sendall(answer)
                conn.close()

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    return srv, th


@pytest.mark.parametrize(
    ("answer", "says"),
    [
        (None, "nothing answered as a Dask scheduler at dask://127.0.0.1:{port} within 1 s"),
        (b"\xff" * 64, "dask://127.0.0.1:{port} answers, but not as a Dask scheduler"),
        (b"HTTP/1.1 400 Bad Request\r\n\r\n", "dask://127.0.0.1:{port} answers, but not as a Dask scheduler"),
    ],
)
def test_an_executor_that_is_not_a_dask_scheduler_is_one_line_after_a_bounded_wait(
    answer: bytes | None, says: str
) -> None:
    """The dashboard's port by mistake (an HTTP server) once hung `softarm sweep` for ever, and garbage
    read as Dask's frames asked for 3 EiB: each is one line naming the executor, within the wait."""
    srv, _ = _serve_tcp(answer)
    port = srv.getsockname()[1]
    t0 = time.monotonic()
    with pytest.raises(ValueError) as e:
        check_executor(f"dask://127.0.0.1:{port}", timeout_s=1.0)
    assert time.monotonic() - t0 < 10.0  # bounded (1 s asked), where it once waited for ever
    assert str(e.value).startswith("executor: " + says.format(port=port)), str(e.value)
    srv.close()


def test_an_executor_nobody_listens_on_is_one_line() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens
    with pytest.raises(ValueError, match=rf"^executor: no Dask scheduler answers at dask://127.0.0.1:{port} \("):
        check_executor(f"dask://127.0.0.1:{port}", timeout_s=1.0)
    with pytest.raises(ValueError, match=r"^executor: no Dask scheduler answers at dask://no-such-host.invalid:8786"):
        check_executor("dask://no-such-host.invalid:8786", timeout_s=1.0)


def test_a_robustness_map_finds_the_stability_boundary(tmp_path: Path) -> None:
    study = Study("pi-mbpi", SHORT_SINE, {"Kp_pos": 20.0, "Kd_pos": 0.3})  # marginal: T_C decides
    m = robustness_map(study, Axis("J", (0.005, 0.045)), Axis("T_C", (0.05, 0.2, 0.4)), "max_abs_error_rad", tmp_path)
    assert m.values.shape == (3, 2)
    assert list(m.stable_cells[:, 0]) == [1.0, 1.0, 0.0]  # unstable at T_C 0.4 s, as the analysis says
    assert m.damping is not None and m.damping.min() < 0 < m.damping.max()
    png = plot_map(m, tmp_path / "map.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="metric: 'warp' is not a metric"):
        robustness_map(study, Axis("J", (0.01,)), Axis("T_C", (0.1,)), "warp", tmp_path)
    with pytest.raises(ValueError, match="spans plant parameters"):
        robustness_map(study, Axis("Kp_pos", (1.0,)), Axis("T_C", (0.1,)), "iae", tmp_path)


@pytest.mark.system
def test_the_sweep_command_prints_one_json_object_and_bad_input_writes_nothing(tmp_path: Path) -> None:
    argv = [SOFTARM, "sweep", "--grid", "Kp_pos=10:12:2", "--plan-set", "duration_s=1", "--json", "--workers", "1"]
    ok = subprocess.run([*argv, "--data-dir", str(tmp_path)], capture_output=True, text=True, check=True)
    out = json.loads(ok.stdout)
    assert out["points"] == 2 and Path(out["summary"]).is_file() and len(out["best"]) == 2
    bad = subprocess.run([SOFTARM, "sweep", "--grid", "Kp_pos=-1:2:2", "--data-dir", str(tmp_path / "b")],
                         capture_output=True, text=True)  # fmt: skip
    assert bad.returncode == 2 and "Kp_pos" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "b").exists()


@pytest.mark.system
def test_the_robustness_command_writes_the_png_and_says_how_much_is_unstable(tmp_path: Path) -> None:
    out = tmp_path / "map.png"
    argv = [SOFTARM, "robustness", "--set", "Kp_pos=20", "--set", "Kd_pos=0.3", "--x", "A=-28140:-18760:2",
            "--y", "T_C=0.1:0.4:2", "--plan-set", "duration_s=1", "--workers", "1", "--out", str(out), "--json",
            "--data-dir", str(tmp_path)]  # fmt: skip
    r = json.loads(subprocess.run(argv, capture_output=True, text=True, check=True).stdout)
    assert r["cells"] == 4 and r["unstable_cells"] >= 1 and out.read_bytes()[:4] == b"\x89PNG"
    bad = subprocess.run([*argv[:8], "--x", "Kp_pos=1:2:2", "--data-dir", str(tmp_path / "b")], capture_output=True,
                         text=True)  # fmt: skip
    assert bad.returncode == 2 and "spans plant parameters" in bad.stderr and not (tmp_path / "b").exists()
