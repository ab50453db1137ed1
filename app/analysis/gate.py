"""The stability gate's judgement: the gains a loop will run, their verdict, and whether they may go.

One implementation for every place gains are judged before they reach a loop: the server's gate
(backend.gate, which adds the audit and the HTTP answer) and `softarm queue add --check` offline.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from app.analysis.summary import ANALYSIS_ERRORS, run_analysis, runs_gains, stability_of
from app.control.gains import PRESETS, resolve
from app.control.layout import Law
from app.errors import one_line
from app.experiments.plans import Plan, plan_loop
from drivers.params import JointParams

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Judgement:
    """What the gate concluded: the gains the loop runs (every key), the verdict (None: none for a law
    without gains, or none found), and `refusal` (None: they may go; else why not, without force)."""

    gains: dict[str, Any]
    verdict: dict[str, Any] | None
    refusal: str | None


def verdict_of(law: Law, gains: dict[str, Any], model: JointParams) -> tuple[dict[str, Any] | None, str]:
    """(the verdict, "") or (None, why there is none); (None, "") for a law that runs no gains.

    An empty verdict for a law that runs gains is no verdict, not a pass: a law without an analysis
    must not reach the loop unjudged.
    """
    try:
        result = run_analysis(stability_of, law, gains, model)
        if result:
            return result, ""
        return None, f"no analysis of the {law.name.lower()} law" if runs_gains(law) else ""
    except ANALYSIS_ERRORS as exc:  # pydantic's ValidationError is a ValueError too
        log.warning("no stability verdict for %s %s: %r", law.name.lower(), gains, exc)
        return None, one_line(exc)


def judge(mode: str, base: dict[str, Any], overrides: dict[str, Any], model: JointParams,
          plan: Plan | None = None) -> Judgement:  # fmt: skip
    """The gains `mode` runs (its `base` gains with `overrides`) judged on `model` in the loop `plan`
    runs (a torque step: the inner loop alone); ValueError naming a gain that is unknown or out of range."""
    full = resolve(mode, {**base, **overrides})[1].model_dump()
    law, judged = plan_loop(plan, PRESETS[mode].law, full) if plan is not None else (PRESETS[mode].law, full)
    verdict, why = verdict_of(law, judged, model)
    if why:
        refusal: str | None = f"gains: no stability verdict for {mode} with these values ({why}); force to apply"
    elif verdict is not None and not verdict["stable"]:
        refusal = f"gains: {mode} unstable by the analysis; force to apply"
    else:
        refusal = None
    return Judgement(full, verdict, refusal)
