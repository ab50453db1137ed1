"""Tests of app.analysis.gate: what the stability gate lets through without force."""

from __future__ import annotations

from typing import Any

import pytest

import app.analysis.gate as gate
from app.control.gains import PRESETS, resolve
from app.control.layout import Law
from app.experiments.plans import RelayPlan, TorqueStepPlan, plan_loop
from drivers.params import JointParams


def test_an_empty_analysis_is_no_verdict_for_any_law_but_off(monkeypatch: pytest.MonkeyPatch) -> None:
    """A law the analysis has nothing for must not reach the loop unjudged (torque mode once did)."""
    monkeypatch.setattr(gate, "stability_of", lambda law, gains, p: {})
    for mode in ("torque", "pid", "pi-mbpi", "p-only"):
        law = PRESETS[mode].law
        verdict, why = gate.verdict_of(law, resolve(mode)[1].model_dump(), JointParams())
        assert verdict is None and why, mode
    for law in (Law.OFF, Law.RELAY):  # they run no gains: nothing to judge
        assert gate.verdict_of(law, {}, JointParams()) == (None, "")


def test_torque_gains_get_a_verdict() -> None:
    def judged(**gains: Any) -> Any:
        return gate.verdict_of(Law.TORQUE, resolve("torque", gains)[1].model_dump(), JointParams())

    verdict, why = judged()
    assert verdict is not None and verdict["stable"] and not why
    verdict, why = judged(Tv=1e-4)
    assert verdict is not None and not verdict["stable"] and verdict["sampled"] is not None


def test_a_torque_plan_is_judged_as_the_inner_loop_it_runs() -> None:
    """A torque step under a cascade runs its inner loop alone (PI-PI's on the sensors): that is judged."""
    cascade = resolve("pi-pi", {"Tv": 1e-4})[1].model_dump()
    law, judged = plan_loop(TorqueStepPlan(), Law.PI_PI, cascade)
    assert law == Law.TORQUE and judged["feedback"] == "sensors" and judged["Kp_tau"] == cascade["Kp_tau"]
    verdict, _ = gate.verdict_of(law, judged, JointParams())
    assert verdict is not None and verdict["stable"]  # on the sensors the observer is not in the loop
    law, judged = plan_loop(TorqueStepPlan(), Law.PI_MBPI, resolve("pi-mbpi", {"Tv": 1e-4})[1].model_dump())
    verdict, _ = gate.verdict_of(law, judged, JointParams())
    assert judged["feedback"] == "model" and verdict is not None and not verdict["stable"]
    assert plan_loop(RelayPlan(), Law.PID, resolve("pid")[1].model_dump()) == (Law.RELAY, {})


def test_the_judgement_names_a_bad_gain_and_says_why_it_refuses() -> None:
    """What the server's gate and `queue add --check` both conclude: unknown or non-numeric keys are
    ValueErrors naming the key; unstable gains a refusal; stable ones none."""
    for bad, named in (({"Kq": 1.0}, "Kq"), ({"Kp": "yes"}, "Kp"), ({"Kp": -1.0}, "Kp")):
        with pytest.raises(ValueError, match=named):
            gate.judge("pid", {}, bad, JointParams())
    assert gate.judge("pi-mbpi", {}, {}, JointParams()).refusal is None
    unstable = gate.judge("pi-mbpi", {}, {"Kp_pos": 200.0}, JointParams())
    assert unstable.refusal == "gains: pi-mbpi unstable by the analysis; force to apply"
    assert unstable.verdict is not None and not unstable.verdict["stable"] and unstable.gains["Kp_pos"] == 200.0
