"""Tests of the verdict the stability gate judges by (app.analysis.summary, app.analysis.sampled).

Every law that runs gains gets a verdict, torque mode too; the cascade's outer-loop rate
(`ratio`) and the velocity observer (`Tv`) count, as they do in the loop; the one way to run
the analysis turns numpy's overflow into an error the interfaces report.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.analysis import SAMPLED_LAWS, sampled_stability
from app.analysis.summary import ANALYSIS_ERRORS, run_analysis, stability_of
from app.analysis.torque import inner_loop_linear, torque_stability
from app.control.gains import PRESETS, resolve
from app.control.laws import LAWS
from app.control.layout import Law
from app.experiments.plans import StepPlan
from app.experiments.runner import simulate_plan
from drivers.params import JointParams

P = JointParams()


def _verdict(controller: str, **overrides: float | str) -> dict:
    return run_analysis(stability_of, PRESETS[controller].law, resolve(controller, overrides)[1].model_dump(), P)


def test_every_law_that_runs_gains_has_a_verdict() -> None:
    """An empty verdict is what the gate refuses as "no verdict": only off and the relay give one."""
    for law, model in ((law, s.gains) for law, s in LAWS.items()):
        verdict = stability_of(law, model().model_dump(), P)
        assert bool(verdict) == (law in SAMPLED_LAWS), law
        assert bool(verdict) == bool(model.model_fields), law


@pytest.mark.parametrize("controller", [name for name, s in PRESETS.items() if s.law in SAMPLED_LAWS])
def test_the_presets_are_stable_as_run(controller: str) -> None:
    verdict = _verdict(controller)
    assert verdict["stable"] and verdict["sampled"]["stable"] and verdict["sampled"]["spectral_radius"] < 1.0


def test_the_torque_loop_alone_is_judged() -> None:
    continuous = torque_stability(P, 3.0, 15.0)
    assert continuous.stable and len(continuous.poles) == 2
    assert _verdict("torque")["poles"] == continuous.model_dump()["poles"]
    # An observer faster than the 2 kHz tick can integrate: the model torque fed back diverges.
    fast = _verdict("torque", Tv=1e-4)
    assert not fast["stable"] and fast["sampled"]["spectral_radius"] > 1.0
    # On the force sensors the loop never reads the observer.
    assert _verdict("torque", Tv=1e-4, feedback="sensors")["stable"]


def test_the_report_takes_the_inner_loop_step_from_the_analysis() -> None:
    step = inner_loop_linear(P, 3.0, 15.0)
    assert 0.0 < step.T_T_s < step.t90_s < 1.0


@pytest.mark.parametrize(("ratio", "stable"), [(1, True), (10, True), (20, True), (50, False), (100, False)])
def test_the_outer_loop_rate_counts(ratio: int, stable: bool) -> None:
    """The continuous analysis (Table 1) runs the outer loop continuously: the same for every ratio."""
    verdict = _verdict("pi-mbpi", ratio=ratio)
    assert verdict["hurwitz_minors"] == _verdict("pi-mbpi")["hurwitz_minors"]
    assert verdict["stable"] is stable and verdict["sampled"]["period_s"] == pytest.approx(ratio / 2000)


@pytest.mark.parametrize(("Tv", "stable"), [(3e-4, False), (0.003, True), (0.01, False)])
def test_the_velocity_observer_counts(Tv: float, stable: bool) -> None:
    """Too fast for the tick, or so slow that the rate term Kd_pos acts on a stale velocity."""
    assert _verdict("pi-mbpi", Tv=Tv)["stable"] is stable


@pytest.mark.slow
@pytest.mark.parametrize(("overrides", "settles"), [({"ratio": 20}, True), ({"ratio": 50}, False),
                                                    ({"Tv": 0.0003}, False)])  # fmt: skip
def test_the_simulator_agrees_with_the_sampled_verdict(overrides: dict, settles: bool) -> None:
    """The nonlinear simulated joint with the compiled laws: a step settles iff the verdict says stable."""
    assert _verdict("pi-mbpi", **overrides)["stable"] is settles
    c = simulate_plan(StepPlan(), "pi-mbpi", overrides).channels()
    tail = slice(-1000, None)
    quiet = bool(np.ptp(c["angle_rad"][tail]) < 0.01 and not c["fault"].any())
    assert quiet is settles


def test_a_sampled_loop_tends_to_the_continuous_one() -> None:
    """At a fast tick the sampled verdict is the continuous one, for gains either side of the edge."""
    for overrides in ({}, {"Kp_pos": 100.0, "Kp_tau": 0.01, "Kd_pos": 0.0}):
        gains = resolve("pi-mbpi", overrides)[1].model_dump() | {"ratio": 1}
        continuous = stability_of(Law.PI_MBPI, gains, P)
        assert (
            sampled_stability(Law.PI_MBPI, gains, P, tick_hz=200_000).stable
            is continuous["stable"]
            is not bool(overrides)
        )


def test_run_analysis_makes_numpy_trouble_an_analysis_error() -> None:
    for trouble in (lambda: np.float64(1e300) * 1e300, lambda: np.float64(1.0) / 0.0, lambda: np.sqrt(-np.ones(1))):
        with pytest.raises(ANALYSIS_ERRORS):
            run_analysis(trouble)
    with pytest.raises(ANALYSIS_ERRORS):  # no loop at all: the ValueError every interface reports
        _verdict("p-only", Kp=0.0)


@pytest.mark.parametrize("overrides", [{"Kp": 0.0, "Ki": 1.0, "Kd": 1.9e-271}, {"Kp": 1.0, "Ki": 1e-200, "Kd": 0.0}])
def test_a_vanishing_gain_is_an_absent_term_in_both_analyses(overrides: dict[str, float]) -> None:
    """No "badly conditioned" warning from scipy (an error under pytest), and the same verdict as 0."""
    zeroed = {k: (0.0 if abs(v) < 1e-12 else v) for k, v in overrides.items()}
    assert _verdict("pid", **overrides)["stable"] is _verdict("pid", **zeroed)["stable"] is True
