"""Tests of app.experiments.plans.check_plan_controller: the one plan/controller rule."""

from __future__ import annotations

import pytest

from app.control.gains import PRESETS
from app.control.laws import LAWS
from app.control.layout import Law
from app.experiments.plans import PLAN_CLASSES, CriticalGainPlan, check_plan_controller, runs_controller
from app.experiments.program import plan_law

CASES = [(kind, name) for kind in PLAN_CLASSES for name in PRESETS]


@pytest.mark.parametrize(("kind", "controller"), CASES, ids=[f"{k}-{c}" for k, c in CASES])
def test_the_rule_is_the_loops(kind: str, controller: str) -> None:
    """Headless, a plan and a controller go together iff the loop's plan_law takes them and a plan
    that runs a controller has one; live, critical-gain never does."""
    plan = PLAN_CLASSES[kind]()
    law = PRESETS[controller].law
    closed = runs_controller(plan)
    allowed = not closed or (law != Law.OFF and (plan.kind != "torque-step" or LAWS[law].torque_loop))
    if closed and law != Law.OFF:  # the loop refuses what the rule refuses, and nothing else
        loop_takes = True
        try:
            plan_law(plan.program(), law)
        except ValueError:
            loop_takes = False
        assert loop_takes is allowed
    for live in (False, True):
        ok = allowed and not (live and isinstance(plan, CriticalGainPlan))
        if ok:
            check_plan_controller(plan, controller, live=live)
        else:
            with pytest.raises(ValueError, match=r"^(--controller|plan\.kind): "):
                check_plan_controller(plan, controller, live=live, field="--controller")


def test_an_unknown_controller_is_named() -> None:
    with pytest.raises(ValueError, match=r"^controller: unknown 'lqr'; allowed: off, "):
        check_plan_controller(PLAN_CLASSES["step"](), "lqr")
