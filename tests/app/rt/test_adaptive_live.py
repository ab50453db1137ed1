"""The adaptive PI-MBPI in the live loop: its estimate published beside the model in force."""

from __future__ import annotations

import math

from app.experiments.plans import SinePlan
from app.rt.client import ControlClient
from app.rt.loop import ControlLoop
from tests.app.rt.test_model_command import send


def test_the_live_loop_publishes_the_adaptive_estimate_and_only_under_that_law(rig) -> None:
    loop, client = rig
    loop: ControlLoop
    client: ControlClient
    assert send(loop, client, client.controller_command("pi-mbpi")).applied
    st = client.state()
    assert all(math.isnan(st[k]) for k in ("adapt_A_ratio", "adapt_friction_nm", "adapt_updates"))
    assert send(loop, client, client.plan_command(SinePlan(duration_s=4.0), "pi-mbpi-adaptive")).applied
    st = client.state()
    assert (st["adapt_A_ratio"], st["adapt_friction_nm"], st["adapt_updates"]) == (1.0, 0.0, 0.0)  # the model
    loop.run(duration_s=4.0, realtime=False)
    st = client.state()
    assert abs(st["adapt_A_ratio"] - 1.0) < 0.05 and 0.08 < st["adapt_friction_nm"] < 0.25  # the paper's rig
    assert st["adapt_updates"] > 4000
    held = client.state()["adapt_updates"]
    loop.run(duration_s=1.0, realtime=False)  # the plan over: the joint holds its last target
    assert client.state()["adapt_updates"] - held < 200  # the estimator holds while the joint rests
