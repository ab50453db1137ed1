"""`softarm bench sweep`: N points of a 10 s sine, on this machine's cores and on a Dask
LocalCluster of the same size, each written to a catalog as a user's sweep is."""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path
from typing import Any

from app.control.gains import PRESETS
from app.studies.evaluate import Study
from app.studies.executors import Progress
from app.studies.points import Axis, random_points
from app.studies.sweep import run_sweep

KEYS = ("Kp_pos", "Ki_pos", "Kp_tau", "Ki_tau")


def bench_sweep(points: int = 10_000, dask: bool = True, progress: Progress | None = None) -> dict[str, Any]:
    """Both executors on the same points (gains ±30 % around pi-mbpi's); figures in seconds."""
    base = PRESETS["pi-mbpi"].gains
    axes = [Axis(k, (0.7 * base[k], 1.3 * base[k])) for k in KEYS]
    pts = random_points(axes, points, seed=0)
    study = Study("pi-mbpi", {"kind": "sine", "duration_s": 10.0})
    cores = os.cpu_count() or 1
    out: dict[str, Any] = {"points": points, "plan": "sine, 10 s", "cores": cores}
    with tempfile.TemporaryDirectory() as tmp:
        local = run_sweep(study, pts, Path(tmp) / "local", "local", progress=progress)
        out["local"] = {"wall_s": local.wall_s, "per_point_ms": local.per_point_ms, "write_s": local.write_s}
        if dask:
            from distributed import LocalCluster

            logging.getLogger("distributed").setLevel(logging.WARNING)  # its INFO lines would bury the figures

            with LocalCluster(n_workers=cores, threads_per_worker=1, processes=True, dashboard_address=None,
                              silence_logs=logging.WARNING) as cl:  # fmt: skip
                address = "dask://" + cl.scheduler_address.removeprefix("tcp://")
                remote = run_sweep(study, pts, Path(tmp) / "dask", address, progress=progress)
            out["dask"] = {"wall_s": remote.wall_s, "per_point_ms": remote.per_point_ms, "write_s": remote.write_s,
                           "ratio_to_local": remote.wall_s / local.wall_s}  # fmt: skip
            same = [r["max_abs_error_rad"] for r in local.rows] == [r["max_abs_error_rad"] for r in remote.rows]
            out["dask"]["same_results"] = same
    return out
