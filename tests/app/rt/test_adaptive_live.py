"""The adaptive PI-MBPI live and in run files: its estimate published beside the model in force."""

from __future__ import annotations

import math

from app.experiments.plans import SinePlan
from app.rt.client import ControlClient
from app.rt.loop import ControlLoop
from tests.app.rt.test_model_command import send


def published(client: ControlClient) -> dict[str, float]:
    """What the loop publishes of the estimate: the latest sample's channels and the state record's count."""
    return {**client.state(), **(client.latest() or {})}


def test_the_live_loop_publishes_the_adaptive_estimate_and_only_under_that_law(rig) -> None:
    loop, client = rig
    loop: ControlLoop
    client: ControlClient
    assert send(loop, client, client.controller_command("pi-mbpi")).applied
    st = published(client)
    assert all(math.isnan(st[k]) for k in ("adapt_A_ratio", "adapt_friction_nm", "adapt_updates"))
    assert send(loop, client, client.plan_command(SinePlan(duration_s=4.0), "pi-mbpi-adaptive")).applied
    st = published(client)
    assert (st["adapt_A_ratio"], st["adapt_friction_nm"], st["adapt_updates"]) == (1.0, 0.0, 0.0)  # the model
    loop.run(duration_s=4.0)
    st = published(client)
    assert abs(st["adapt_A_ratio"] - 1.0) < 0.05 and 0.08 < st["adapt_friction_nm"] < 0.25  # the paper's rig
    assert st["adapt_updates"] > 4000
    held = client.state()["adapt_updates"]
    loop.run(duration_s=1.0)  # the plan over: the joint holds its last target
    assert client.state()["adapt_updates"] - held < 200  # the estimator holds while the joint rests


def test_the_estimate_is_in_every_sample_and_so_in_run_files(tmp_path) -> None:
    """Headless and live write the same channels: the estimate per sample under the adaptive law
    (its convergence, in the run file), NaN under any other."""
    import numpy as np

    from app.experiments.catalog import Catalog
    from app.experiments.runfile import read_run
    from app.experiments.service import run_experiment
    from drivers.sim.params import PlantParams

    plant = PlantParams(B=PlantParams().B * 1.2)
    adaptive = run_experiment(SinePlan(duration_s=6.0), "pi-mbpi-adaptive", plant=plant, data_dir=tmp_path)
    fixed = run_experiment(SinePlan(duration_s=1.0), "pi-mbpi", plant=plant, data_dir=tmp_path)
    _, ch = read_run(Catalog(tmp_path).get(adaptive.run_id).path)  # type: ignore[union-attr]
    ratio = ch["adapt_A_ratio"]
    assert ratio[0] == 1.0 and np.all(np.isfinite(ratio)) and abs(ratio[-1] - 1 / 1.2) < 0.05  # converged
    assert np.all(np.isfinite(ch["adapt_friction_nm"]))
    _, ch = read_run(Catalog(tmp_path).get(fixed.run_id).path)  # type: ignore[union-attr]
    assert np.all(np.isnan(ch["adapt_A_ratio"])) and np.all(np.isnan(ch["adapt_friction_nm"]))
