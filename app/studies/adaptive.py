"""`softarm bench adaptive`: the fixed and the adaptive PI-MBPI over the tuner's scenarios, on the
paper's demands (issue 12's targets).

The scenarios are `softarm tune`'s (J 0.0085 and 0.036 kg·m², each nominal and with A, B at
0.8 / 1.2; the controller's model stays the paper's): the step (a) and the sine (b) on each; the
steps at J 0.036 are the load experiment (c), the 0.8 kg on from the start. Per run the
targets: overshoot below 10 %, rise time at most 1.2 × the fixed PI-MBPI's on the nominal
actuator with the same inertia, and for the sine a largest error at most ⅓ of PID-ZN's there.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from app.experiments.plans import Plan, SinePlan, StepPlan
from app.experiments.runner import simulate_plan
from app.experiments.service import all_metrics
from app.paper import PAPER
from app.studies.tune import Scenario, scenarios

LAWS = ("pi-mbpi", "pi-mbpi-adaptive")
REFERENCE = "pid-zn"
RISE_FACTOR = 1.2
SINE_SHARE = 1.0 / 3.0


def _metrics(plan: Plan, controller: str, s: Scenario) -> dict[str, Any]:
    r = simulate_plan(plan, controller, plant=s.plant())
    return all_metrics(r.plan, r.data, r.model.dp_max)


def _plans(s: Scenario) -> list[tuple[str, Plan]]:
    return [("step", StepPlan()), ("sine", SinePlan())]


def bench_adaptive(spread: float = 0.2, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Every scenario × plan for both laws (and PID-ZN's sine), the targets judged: JSON-ready."""
    say = progress or (lambda _m: None)
    limit = PAPER.overshoot_max_pct.value
    cases = scenarios(spread)
    runs: dict[tuple[str, str, str], dict[str, Any]] = {}
    for s in cases:
        say(s.name)
        for kind, plan in _plans(s):
            for law in LAWS:
                runs[(s.name, kind, law)] = _metrics(plan, law, s)
            if kind == "sine":
                runs[(s.name, kind, REFERENCE)] = _metrics(plan, REFERENCE, s)
    nominal = {s.J: s.name for s in cases if s.A_scale == s.B_scale == 1.0}
    rows: list[dict[str, Any]] = []
    for s in cases:
        for kind, _ in _plans(s):
            row: dict[str, Any] = {"scenario": s.name, "plan": kind}
            for law in LAWS:
                m = runs[(s.name, kind, law)]
                entry: dict[str, Any] = {k: m.get(k) for k in ("overshoot_pct", "rise_time_s", "max_abs_error_rad")}
                if kind == "sine":
                    bound = SINE_SHARE * float(runs[(s.name, kind, REFERENCE)]["max_abs_error_rad"])
                    entry["bound_rad"] = bound
                    entry["met"] = m["max_abs_error_rad"] <= bound
                else:
                    base = runs[(nominal[s.J], kind, "pi-mbpi")]["rise_time_s"]
                    rise, over = m.get("rise_time_s"), m.get("overshoot_pct")
                    entry["rise_bound_s"] = None if base is None else RISE_FACTOR * base
                    entry["met"] = bool(over is not None and over < limit and rise is not None and base is not None
                                        and rise <= RISE_FACTOR * base)  # fmt: skip
                row[law] = entry
            rows.append(row)
    met = {law: sum(r[law]["met"] for r in rows) for law in LAWS}
    return {"spread": spread, "rows": rows, "met": met, "cases": len(rows), "overshoot_limit_pct": limit}
