"""The plan models keep every reference angle within the joint limits, however the fields combine."""

from __future__ import annotations

from typing import Any

import pytest

from app.experiments.plans import ANGLE_BOUND_RAD, PLAN_KINDS, parse_plan
from app.experiments.program import angle_extent_rad

BEYOND_THE_BOUND: list[tuple[dict[str, Any], str]] = [
    ({"kind": "sine", "offset_rad": 1.0, "amplitude_rad": 1.5}, "amplitude_rad"),  # 2.5 rad at its peak
    ({"kind": "sine", "offset_rad": -0.6, "amplitude_rad": 0.91}, "amplitude_rad"),
    ({"kind": "step", "steps": [[0.1, 0.2], [0.5, 1.6]]}, "steps"),
    ({"kind": "load", "steps": [[0.1, -1.51]]}, "steps"),
]


@pytest.mark.parametrize(("data", "field"), BEYOND_THE_BOUND)
def test_a_plan_whose_reference_leaves_the_bound_is_refused_naming_the_field(data: dict[str, Any], field: str) -> None:
    with pytest.raises(ValueError, match=rf"^{field}: the reference angle reaches .* within ±1\.5 rad") as exc:
        parse_plan(data)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize(
    "data",
    [
        {"kind": "sine", "offset_rad": 1.0, "amplitude_rad": 0.5},  # exactly at the bound
        {"kind": "sine", "offset_rad": -0.5, "amplitude_rad": 1.0},
        {"kind": "step", "steps": [[0.1, -1.5]], "initial_rad": 1.5},
        *({"kind": kind} for kind in PLAN_KINDS),  # every default
    ],
)
def test_a_plan_within_the_bound_is_accepted(data: dict[str, Any]) -> None:
    assert angle_extent_rad(parse_plan(data).program()) <= ANGLE_BOUND_RAD


def test_a_multisines_crest_is_the_whole_tables_and_is_found_once_per_program() -> None:
    """Drawn in chunks it is the figure a whole table gives (bit for bit); a plan read again (the
    API rebuilds the running plan at each poll) finds it in the cache, not in an hour of ticks."""
    import numpy as np

    from app.experiments.plans import CREST_CHUNK_TICKS, MultisinePlan, unit_crest
    from app.experiments.program import N_PROGRAM_OUT, OUT_DP, Prog, reference_table

    seconds = 2.5 * CREST_CHUNK_TICKS / 2000.0  # two chunks and a part
    prog = MultisinePlan(duration_s=seconds).program()
    prog[Prog.AMP] = 1.0
    t = np.arange(0.0, seconds, 1.0 / 2000.0)
    whole = np.empty((t.size, N_PROGRAM_OUT))
    reference_table(prog, t, whole)
    assert unit_crest(prog.tobytes(), t.size) == float(np.max(np.abs(whole[:, OUT_DP])))
    before = unit_crest.cache_info()
    MultisinePlan(duration_s=3600.0)
    MultisinePlan(duration_s=3600.0)
    after = unit_crest.cache_info()
    assert after.misses - before.misses == 1 and after.hits - before.hits >= 1


def test_a_live_runs_metrics_come_from_its_plan_not_from_the_headless_service() -> None:
    """The recorder takes a plan's metrics from the plan (metrics_of), so it imports neither the
    headless service nor the engine it runs."""
    import subprocess
    import sys

    code = "import sys, app.rt.recorder; print('app.experiments.service' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("kind", PLAN_KINDS)
def test_each_plan_names_the_metrics_its_runs_have(kind: str) -> None:
    """A plan's metric keys are its tracking ones (in its unit) and its own, in that order."""
    from app.experiments.metrics import metric_keys
    from app.experiments.plans import PLAN_CLASSES, run_metric_keys

    cls = PLAN_CLASSES[kind]
    common = metric_keys(cls.metric_unit) if cls.metric_unit else ()
    assert run_metric_keys(kind) == (*common, *cls.own_metrics) and set(common).isdisjoint(cls.own_metrics)
