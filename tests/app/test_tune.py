"""`softarm tune`: demands, cheap rejection of unstable candidates, scoring, the search and its CLI."""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np
import pytest

from app.analysis.summary import stability_of
from app.control.gains import PRESETS, resolve
from app.studies import tune as tune_mod
from app.studies.evaluate import linear_model
from app.studies.tune import (
    REJECTED_SCORE,
    VIOLATION_CAP,
    Demand,
    Scorer,
    TuneSpec,
    parse_demands,
    scenarios,
    search_space,
    tune,
)

# A short step plan keeps each run ~1 ms; tiny budgets keep the searches ~1 s.
SHORT_STEP: dict[str, Any] = {"kind": "step", "duration_s": 2.0, "steps": [[0.2, 0.4]]}
SHORT_SINE: dict[str, Any] = {"kind": "sine", "duration_s": 2.0}


def short_spec(**kw: Any) -> TuneSpec:
    base: dict[str, Any] = {"controller": "pi-mbpi", "plans": (SHORT_STEP,), "budget": 15, "spread": 0.0, "workers": 1}
    return TuneSpec(**{**base, **kw})


# -- demands ------------------------------------------------------------------------------------


def test_demands_parse_to_metrics_and_limits() -> None:
    demands = parse_demands(" overshoot<10, settle<0.5,rise<0.3,error<0.02 ")
    assert [(d.name, d.metric, d.limit) for d in demands] == [
        ("overshoot", "overshoot_pct", 10.0),
        ("settle", "settling_time_s", 0.5),
        ("rise", "rise_time_s", 0.3),
        ("error", "max_abs_error_rad", 0.02),
    ]
    assert parse_demands("") == ()


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ("overshot<10", ["demands", "'overshot'", "allowed: overshoot, settle, rise, error"]),
        ("overshoot>10", ["demands", "'overshoot>10'", "NAME<LIMIT", "overshoot, settle, rise, error"]),
        ("overshoot<ten", ["demands", "overshoot", "number"]),
        ("settle<-1", ["demands", "settle", "positive"]),
        ("settle<nan", ["demands", "settle", "finite"]),
        ("rise<1,rise<2", ["demands", "rise", "twice"]),
    ],
)
def test_bad_demands_name_the_field_and_the_allowed_names(text: str, named: list[str]) -> None:
    with pytest.raises(ValueError) as err:
        parse_demands(text)
    for part in named:
        assert part in str(err.value)


def test_violation_is_relative_and_never_counts_as_the_cap() -> None:
    d = Demand("overshoot", 10.0)
    assert d.violation(9.9) == 0.0
    assert d.violation(11.0) == pytest.approx(0.1)
    assert d.violation(None) == VIOLATION_CAP  # never rose: worse than any number
    assert d.violation(1e9) == VIOLATION_CAP


# -- search space and scenarios -----------------------------------------------------------------


@pytest.mark.parametrize("controller", ["pi-mbpi", "pi-mbpi-adaptive", "pi-pi", "pid"])
def test_search_ranges_are_positive_and_inside_the_gains_models(controller: str) -> None:
    bounds = search_space(controller)
    assert all(0.0 < lo < hi for lo, hi in bounds.values())
    for corner in (0, 1):
        resolve(controller, {k: b[corner] for k, b in bounds.items()})  # raises if outside the model


def test_untunable_controller_names_the_allowed_ones() -> None:
    with pytest.raises(ValueError, match=r"controller: 'torque'.*allowed: pi-mbpi, pi-mbpi-adaptive, pi-pi, pid"):
        search_space("torque")


def test_scenarios_cover_both_inertias_and_the_actuator_corners() -> None:
    s = scenarios(0.2)
    assert {round(x.J, 4) for x in s} == {0.0085, 0.036}
    assert {(x.A_scale, x.B_scale) for x in s} == {(1.0, 1.0), (0.8, 0.8), (0.8, 1.2), (1.2, 0.8), (1.2, 1.2)}
    nominal, corner = s[0].plant(), s[3].plant()  # A×1.2, B×0.8
    scales = (corner.A / nominal.A, corner.B / nominal.B)
    assert scales == pytest.approx((1.2, 0.8))
    assert len(scenarios(0.0)) == 2


# -- cheap rejection ----------------------------------------------------------------------------


def _spy_on_run_points(monkeypatch: pytest.MonkeyPatch) -> list[dict[str, Any]]:
    """Record every point the scorer sends to the executor (and still run it)."""
    seen: list[dict[str, Any]] = []
    real = tune_mod.run_points

    def spy(study: Any, points: list[dict[str, Any]], *args: Any, **kw: Any) -> list[dict[str, Any]]:
        seen.extend(points)
        return real(study, points, *args, **kw)

    monkeypatch.setattr(tune_mod, "run_points", spy)
    return seen


def test_unstable_candidate_is_rejected_without_simulation(monkeypatch: pytest.MonkeyPatch) -> None:
    # Stable on the nominal plant, unstable with the load: every scenario's model must be checked.
    unstable = {"Kp": 5.0, "Ki": 100.0, "Kd": 1e-4}
    law = PRESETS["pid"].law
    verdicts = [
        stability_of(law, resolve("pid", unstable)[1].model_dump(), linear_model(s.plant())) for s in scenarios(0.2)
    ]
    assert verdicts[0]["stable"] and not all(v["stable"] for v in verdicts)

    seen = _spy_on_run_points(monkeypatch)
    scorer = Scorer(short_spec(controller="pid", spread=0.2))
    stable = {"Kp": 0.4, "Ki": 7.0, "Kd": 0.08}
    x = np.log10([[unstable[k] for k in scorer.bounds], [stable[k] for k in scorer.bounds]]).T  # (n_gains, S)
    scores = scorer(x)

    assert scores[0] == REJECTED_SCORE and scores[1] < REJECTED_SCORE
    assert (scorer.candidates, scorer.rejected_unstable, scorer.evaluations) == (2, 1, 1)
    assert len(seen) == len(scenarios(0.2)) and all(p["Kp"] == 0.4 for p in seen)


def test_min_damping_also_rejects_before_simulation(monkeypatch: pytest.MonkeyPatch) -> None:
    seen = _spy_on_run_points(monkeypatch)
    scorer = Scorer(short_spec(min_damping=0.5))  # the retuned preset's least damping is ≈ 0.29
    x = np.log10([[resolve("pi-mbpi")[1].model_dump()[k]] for k in scorer.bounds])
    assert scorer(x)[0] == REJECTED_SCORE
    assert scorer.rejected_unstable == 1 and not seen


# -- scoring and the search ---------------------------------------------------------------------


def test_several_plans_are_normalised_by_the_controllers_own_preset() -> None:
    scorer = Scorer(short_spec(plans=(SHORT_STEP, SHORT_SINE), demands=()))
    own, paper = scorer.score_presets()
    assert own.name == "pi-mbpi" and own.score == pytest.approx(1.0)  # its worst case on each plan is the unit
    assert paper.score > 1.0  # the paper's gains are worse than the retuned ones on some plan
    assert set(own.metrics) == {"step", "sine"}


def test_small_tune_finds_stable_gains_no_worse_than_the_preset() -> None:
    spec = short_spec(budget=20, spread=0.2, workers=2, demands=parse_demands("overshoot<10"))
    result = tune(spec)
    preset = result.presets[0]
    assert preset.name == "pi-mbpi"
    assert result.best.score <= preset.score  # same scoring; the preset seeds the search
    assert result.best.stable
    full = resolve("pi-mbpi", result.gains)[1].model_dump()
    law = PRESETS["pi-mbpi"].law
    assert all(stability_of(law, full, linear_model(s.plant()))["stable"] for s in scenarios(0.2))
    assert set(result.gains) == {"Kp_pos", "Ki_pos", "Kd_pos", "Kp_tau", "Ki_tau"}
    assert result.candidates <= spec.budget
    assert result.evaluations + result.rejected_unstable == result.candidates
    worst = result.best.metrics["step"]["worst"]
    per_scenario = result.best.metrics["step"]["scenarios"].values()
    assert len(per_scenario) == 10
    assert worst["iae"] == pytest.approx(max(m["iae"] for m in per_scenario))


def test_the_adaptive_law_meets_the_demands_over_the_spread_where_the_fixed_one_does_not() -> None:
    """The paper's step over tune's ten scenarios, the default demands: the adaptive preset meets
    them (worst overshoot 8.8 %, at J 0.036, A × 0.8, B × 1.2), the fixed PI-MBPI does not (29 %)."""
    adaptive, fixed = Scorer(TuneSpec("pi-mbpi-adaptive", workers=1)).score_presets()
    assert (adaptive.name, fixed.name) == ("pi-mbpi-adaptive", "pi-mbpi")
    assert adaptive.meets_demands and adaptive.stable and not fixed.meets_demands
    assert adaptive.worst("step", "overshoot_pct") < 10.0 < fixed.worst("step", "overshoot_pct")


def test_same_seed_same_gains() -> None:
    spec = short_spec(controller="pid", budget=15, seed=3)
    first, second = tune(spec), tune(spec)
    assert first.gains == second.gains
    assert first.best.score == second.best.score
    assert (first.evaluations, first.rejected_unstable) == (second.evaluations, second.rejected_unstable)
    assert first.history == second.history


# -- the command --------------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    from app.cli import build_parser

    return build_parser()


def test_tune_json_prints_one_object(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["tune", "--controller", "pid", "--budget", "10", "--spread", "0", "--workers", "1", "--json",
            "--plan-set", "duration_s=2", "--plan-set", "steps=[[0.2, 0.4]]"]  # fmt: skip
    args = _parser().parse_args(argv)
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)  # exactly one JSON document
    assert {"gains", "metrics", "meets_demands", "evaluations"} <= set(out)
    assert set(out["gains"]) == {"Kp", "Ki", "Kd"}
    assert isinstance(out["meets_demands"], bool) and out["evaluations"] >= 1
    assert set(out["presets"]) == {"pid-zn", "pid-chr"}
    assert out["metrics"]["step"]["worst"]["iae"] > 0.0


def test_tune_table_names_units_and_presets(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["tune", "--budget", "5", "--spread", "0", "--workers", "1", "--plan-set", "duration_s=2",
            "--plan-set", "steps=[[0.2, 0.4]]"]  # fmt: skip
    args = _parser().parse_args(argv)
    assert args.func(args) == 0
    out = capsys.readouterr().out
    for text in ("tuned", "pi-mbpi-paper", "Kp_pos", "(N·m/rad)", "IAE", "(rad·s)", "overshoot<10"):
        assert text in out


@pytest.mark.parametrize(
    ("option", "named"),
    [
        (["--demands", "overshoot>10"], "demands"),
        (["--controller", "torque"], "--controller"),
        (["--plan", "load"], "--plan"),
        (["--objective", "ise"], "--objective"),
        (["--budget", "1"], "--budget"),
        (["--spread", "0.5"], "--spread"),
        (["--min-damping", "nan"], "--min-damping"),
        (["--executor", "ray://x"], "--executor"),
    ],
)
def test_tune_bad_input_is_a_usage_error_and_prints_nothing(
    option: list[str], named: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from app.cli import main

    assert main(["tune", "--json", *option]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("softarm: error:") and named in err and len(err.splitlines()) == 1


def test_a_calibration_centres_the_scenarios_and_is_the_controllers_model() -> None:
    """tune --calibration: the scenarios spread about the profile's A, B and J (and J with the
    paper's load), and every point runs the PI-MBPI on the profile's model."""
    from app.studies.evaluate import Study, evaluate
    from app.studies.tune import TuneSpec, scenarios
    from drivers.params import JointParams
    from drivers.sim.params import PlantParams

    model = JointParams(A=-20000.0, B=150.0, J=0.011).model_dump()
    out = scenarios(0.2, model)
    nominal = [s for s in out if s.A_scale == s.B_scale == 1.0]
    assert [s.point() for s in nominal] == [
        {"J": 0.011, "A": -20000.0, "B": 150.0},
        {"J": PlantParams(J=0.011).inertia_with_load(0.8), "A": -20000.0, "B": 150.0},
    ]
    assert {s.point()["A"] for s in out} == {-20000.0 * 0.8, -20000.0, -20000.0 * 1.2}
    plan = {"kind": "step", "duration_s": 1.0, "steps": [[0.1, 0.3]]}
    point = {"A": -20000.0, "B": 150.0, "J": 0.011, "seed": 1}
    told = evaluate(Study("pi-mbpi", plan, model=model), point)["metrics"]
    untold = evaluate(Study("pi-mbpi", plan), point)["metrics"]
    assert told["iae"] != untold["iae"]  # the model the controller runs on is the calibration's
    with pytest.raises(ValueError, match=r"model\.A"):
        TuneSpec("pi-mbpi", model={**model, "A": 5.0}).validate()
