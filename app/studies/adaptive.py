"""`softarm bench adaptive`: the fixed and the adaptive PI-MBPI over the tuner's scenarios, on the
paper's demands (issue 12's targets).

The scenarios are `softarm tune`'s (J 0.0085 and 0.036 kg·m², each nominal and with A, B at
0.8 / 1.2; the controller's model stays the paper's): the step (a) and the sine (b) on each; the
steps at J 0.036 are the load experiment (c), the 0.8 kg on from the start. Per run the
targets: overshoot below 10 %, rise time at most 1.2 × the fixed PI-MBPI's on the nominal
actuator with the same inertia, and for the sine a largest error at most ⅓ of PID-ZN's there.
Then the same through a drift: the bare joint's B falling 20 % over 60 s (a warming muscle), a
minute of 0.4 rad steps (every step judged, against the fixed law's steps without the drift) and
a minute of the sine (against PID-ZN's on the drifting joint).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from app.experiments.plans import Plan, SinePlan, StepPlan
from app.experiments.runner import run_metrics, simulate_plan
from app.paper import PAPER
from app.studies.tune import J_NO_LOAD, Scenario, scenarios
from drivers.sim.params import PlantParams

LAWS = ("pi-mbpi", "pi-mbpi-adaptive")
REFERENCE = "pid-zn"
RISE_FACTOR = 1.2
SINE_SHARE = 1.0 / 3.0


DRIFT = PlantParams(J=J_NO_LOAD, drift_B_pct=-20.0, drift_s=60.0)
DRIFT_NAME = "J=0.0085 B −20 % over 60 s"
DRIFT_STEPS = StepPlan(steps=[(0.5 + 5.0 * k, 0.4 if k % 2 == 0 else 0.0) for k in range(12)], duration_s=60.5)
DRIFT_SINE = SinePlan(duration_s=60.0)


def _metrics(plan: Plan, controller: str, s: Scenario | PlantParams) -> dict[str, Any]:
    return run_metrics(simulate_plan(plan, controller, plant=s.plant() if isinstance(s, Scenario) else s))


def _judged(kind: str, m: dict[str, Any], rise_base: float | None, sine_ref: float | None) -> dict[str, Any]:
    """One run's figures and whether it meets its targets (overshoot and rise, or the sine's error)."""
    entry: dict[str, Any] = {k: m.get(k) for k in ("overshoot_pct", "rise_time_s", "max_abs_error_rad")}
    if kind == "sine":
        bound = SINE_SHARE * float(sine_ref or 0.0)
        entry["bound_rad"] = bound
        entry["met"] = bool(m["max_abs_error_rad"] <= bound)
        return entry
    rise, over = m.get("rise_time_s"), m.get("overshoot_pct")
    entry["rise_bound_s"] = None if rise_base is None else RISE_FACTOR * rise_base
    entry["met"] = bool(over is not None and over < PAPER.overshoot_max_pct.value and rise is not None
                        and rise_base is not None and rise <= RISE_FACTOR * rise_base)  # fmt: skip
    return entry


PLANS: tuple[tuple[str, Plan], ...] = (("step", StepPlan()), ("sine", SinePlan()))
"""The paper's experiments (a) and (b) on every scenario (the J 0.036 steps are (c))."""


def bench_adaptive(spread: float = 0.2, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Every scenario × plan for both laws (and PID-ZN's sine), the targets judged: JSON-ready."""
    say = progress or (lambda _m: None)
    cases = scenarios(spread)
    runs: dict[tuple[str, str, str], dict[str, Any]] = {}
    for s in cases:
        say(s.name)
        for kind, plan in PLANS:
            for law in LAWS:
                runs[(s.name, kind, law)] = _metrics(plan, law, s)
            if kind == "sine":
                runs[(s.name, kind, REFERENCE)] = _metrics(plan, REFERENCE, s)
    nominal = {s.J: s.name for s in cases if s.A_scale == s.B_scale == 1.0}
    rows: list[dict[str, Any]] = []
    for s in cases:
        for kind, _ in PLANS:
            base = runs[(nominal[s.J], kind, "pi-mbpi")]["rise_time_s"] if kind == "step" else None
            sine_ref = runs[(s.name, kind, REFERENCE)]["max_abs_error_rad"] if kind == "sine" else None
            judged = {law: _judged(kind, runs[(s.name, kind, law)], base, sine_ref) for law in LAWS}
            rows.append({"scenario": s.name, "plan": kind, **judged})
    say(DRIFT_NAME)
    steady = DRIFT.model_copy(update={"drift_B_pct": 0.0})
    base = _metrics(DRIFT_STEPS, "pi-mbpi", steady)["rise_time_s"]
    sine_ref = _metrics(DRIFT_SINE, REFERENCE, DRIFT)["max_abs_error_rad"]
    for kind, plan in (("step", DRIFT_STEPS), ("sine", DRIFT_SINE)):
        judged = {law: _judged(kind, _metrics(plan, law, DRIFT), base, sine_ref) for law in LAWS}
        rows.append({"scenario": DRIFT_NAME, "plan": kind, **judged})
    met = {law: sum(r[law]["met"] for r in rows) for law in LAWS}
    return {
        "spread": spread,
        "rows": rows,
        "met": met,
        "cases": len(rows),
        "overshoot_limit_pct": PAPER.overshoot_max_pct.value,
    }
