"""What the project must show on the default plant with the default gains (the paper's outcome)."""

from __future__ import annotations

import pytest

from app.analysis import cascade_stability, identify
from app.control.gains import PRESETS, RETUNED_CASCADE
from app.experiments.critical import find_critical_gain
from app.experiments.plans import LoadPlan, SinePlan, StepPlan
from app.experiments.runner import run_metrics, simulate_plan
from app.paper import PAPER
from drivers.params import JointParams
from drivers.sim.params import PlantParams

PIDS = ("pid-zn", "pid-chr")
DEMAND_3_PCT = PAPER.overshoot_max_pct.value  # overshoot < 10 %


def _metrics(plan, controller: str) -> dict:
    return run_metrics(simulate_plan(plan, controller))


def test_pi_mbpi_tracks_the_sine_with_a_third_of_the_pid_error() -> None:
    """Experiment (b): 0.15 sin(2t)."""
    mbpi = _metrics(SinePlan(), "pi-mbpi")["max_abs_error_rad"]
    for pid in PIDS:
        assert mbpi <= _metrics(SinePlan(), pid)["max_abs_error_rad"] / 3.0


def test_pi_mbpi_rises_faster_than_both_pids_with_overshoot_under_10_percent() -> None:
    """Experiment (a) and Demand 3."""
    mbpi = _metrics(StepPlan(), "pi-mbpi")
    assert mbpi["overshoot_pct"] < DEMAND_3_PCT
    for pid in PIDS:
        assert mbpi["rise_time_s"] < _metrics(StepPlan(), pid)["rise_time_s"]


def test_pi_mbpi_stays_within_the_overshoot_demand_with_the_load() -> None:
    """Experiment (c): J 0.0085 → 0.036 kg·m²; the retuned cascade keeps Demand 3."""
    assert _metrics(LoadPlan(), "pi-mbpi")["overshoot_pct"] < DEMAND_3_PCT


def test_the_papers_raw_cascade_gains_overshoot_far_beyond_the_demand() -> None:
    """Why the defaults are retuned: with the paper's gains the step overshoots."""
    assert _metrics(StepPlan(), "pi-mbpi-paper")["overshoot_pct"] > 30.0
    assert PRESETS["pi-mbpi-paper"].gains == PAPER.cascade_gains
    s = cascade_stability(JointParams(), **PAPER.cascade_gains)
    assert s.damping_min < 0.05


@pytest.mark.parametrize("J", [PAPER.J.value, PAPER.J_load.value])
@pytest.mark.parametrize("T_C", [0.08, PAPER.T_C_s.value])
def test_the_retuned_cascade_is_well_damped_over_load_and_pcu_lag(J: float, T_C: float) -> None:
    g = RETUNED_CASCADE
    s = cascade_stability(JointParams(J=J, T_C=T_C), g["Kp_pos"], g["Ki_pos"], g["Kp_tau"], g["Ki_tau"], g["Kd_pos"])
    assert s.stable and s.damping_min > 0.25


def test_model_numbers_match_the_notes_within_2_percent() -> None:
    ident = identify(JointParams())
    for name in ("T_J_s", "zeta", "K_J", "T_L_s", "T_A_s", "TL_over_TA"):
        assert getattr(ident, name) == pytest.approx(getattr(PAPER, name).recomputed_value, rel=0.02), name


def test_the_critical_gain_experiment_finds_the_linear_ultimate_gain_without_friction() -> None:
    """ZN on the simulator: with hysteresis off the P-only loop oscillates where the linear model says."""
    from app.analysis import ultimate_gain_linear

    found = find_critical_gain(plant=PlantParams(hysteresis=0.0))
    linear = ultimate_gain_linear(JointParams())
    assert found.K_crit == pytest.approx(linear.K_crit, rel=0.1)
    assert found.T_crit_s == pytest.approx(linear.T_crit_s, rel=0.1)
    assert found.zn.Kp == pytest.approx(0.6 * found.K_crit)


def test_friction_raises_the_critical_gain() -> None:
    """The cord/tube friction damps small oscillations: the simulator needs more gain to oscillate."""
    with_friction = find_critical_gain().K_crit
    without = find_critical_gain(plant=PlantParams(hysteresis=0.0)).K_crit
    assert with_friction > without
