"""Relay auto-tuning: the limit cycle gives the ultimate gain and period the analysis predicts."""

from __future__ import annotations

import numpy as np
import pytest

from app.analysis.relay import relay_estimate
from app.analysis.stability import ultimate_gain_linear
from app.analysis.tuning import ziegler_nichols
from app.experiments.plans import RelayPlan, parse_plan
from app.experiments.runner import run_metrics, simulate_plan
from drivers.params import JointParams
from drivers.sim.params import PlantParams


def test_without_friction_the_relay_finds_the_linear_ultimate_gain_and_period() -> None:
    linear = ultimate_gain_linear(JointParams())
    # A small cycle (d 0.3 kg/cm², ±0.047 rad) stays where the linear model holds.
    m = run_metrics(simulate_plan(RelayPlan(relay_dp_kgcm2=0.3), "pid", plant=PlantParams(hysteresis=0.0)))
    assert m["K_crit"] == pytest.approx(linear.K_crit, rel=0.03)
    assert m["T_crit_s"] == pytest.approx(linear.T_crit_s, rel=0.05)
    assert m["relay_cycles"] >= 10
    assert m["zn_pid"] == ziegler_nichols(m["K_crit"], m["T_crit_s"], "PID").model_dump()


def test_the_cycle_stays_small_and_friction_raises_the_apparent_gain() -> None:
    run = simulate_plan(RelayPlan(angle_rad=0.3), "pid-zn")
    c = run.channels()
    settled = c["t_s"] > 2.0
    assert np.max(np.abs(c["angle_rad"][settled] - 0.3)) < 0.1 and c["fault"].max() == 0.0
    m = run_metrics(run)
    # Dahl friction damps a small cycle: the describing function sees a stiffer loop.
    assert m["K_crit"] > ultimate_gain_linear(JointParams()).K_crit
    assert m["T_crit_s"] == pytest.approx(0.19, rel=0.1)


def test_no_cycle_no_estimate() -> None:
    t = np.arange(2000) / 2000.0
    flat = np.zeros_like(t)
    assert relay_estimate(t, flat, flat, flat, 0.2, 0.0) is None


def test_a_relay_plan_leaves_time_for_the_estimate() -> None:
    with pytest.raises(ValueError, match="settle_s"):
        parse_plan({"kind": "relay", "duration_s": 2.0, "settle_s": 1.8})
    with pytest.raises(ValueError, match="relay_dp_kgcm2"):
        parse_plan({"kind": "relay", "relay_dp_kgcm2": 1.5})  # bounded: at most 1 kg/cm²
