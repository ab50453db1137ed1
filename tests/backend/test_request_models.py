"""Property tests on the request models and the analysis behind them: no input gets past them
as a value JSON cannot carry, and no error about an input is itself an error to report.

Every request model of backend.schemas is found by reflection (a new one is covered without
editing this file). Any JSON-able value, the non-finite floats `1e400` parses to, huge and tiny
ones, booleans and nested junk, gives either a model whose dump is strict JSON or a
ValidationError whose one-line message and 422 error list are strict JSON (allow_nan=False).
Then the values that pass the models: every valid model and valid gains give an analysis the
wire type holds, or one of the errors the routes turn into a 422 or a verdict, never a 500.
"""

from __future__ import annotations

import inspect
import json
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel, ValidationError

from app.analysis.summary import ANALYSIS_ERRORS, analyze, run_analysis
from app.bounds import field_bounds
from app.channels import K_T, N_CHANNELS
from app.control.gains import PRESETS, resolve
from app.control.laws import LAWS
from app.control.layout import N_GAINS
from app.errors import json_safe, validation_message
from app.experiments.plans import (
    PLAN_KINDS,
    CriticalGainPlan,
    LoadPlan,
    OpenLoopStepPlan,
    RelayPlan,
    SinePlan,
    StepPlan,
    TorqueStepPlan,
    all_metric_keys,
    run_metric_keys,
)
from backend import schemas
from backend.main import jsonable_errors
from backend.schemas import AnalysisPublic, StabilityPublic
from drivers.params import JointParams
from drivers.sim.params import PlantParams

REQUEST_MODELS = sorted(
    (
        m
        for _, m in inspect.getmembers(schemas, inspect.isclass)
        if issubclass(m, schemas.InModel) and m is not schemas.InModel
    ),
    key=lambda m: m.__name__,
)
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e300, -1e300, 1e400, -1e400, 5e-324, 2.0**63, -0.0]),
    st.integers(min_value=-(10**30), max_value=10**30),
)
LEAVES = st.one_of(st.none(), st.booleans(), NUMBERS, st.text(max_size=12), st.sampled_from([*PRESETS, *PLAN_KINDS]))
JSONISH = st.recursive(
    LEAVES, lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.text(max_size=8), kids, max_size=3),
    max_leaves=12,
)  # fmt: skip


def strict_json(value: Any) -> str:
    """JSON as a response carries it: no NaN, no Infinity (json.dumps raises on them)."""
    return json.dumps(value, allow_nan=False)


OTHER_KEYS = ["kind", "steps", "Kp", "Ki", "J", "T_C", "amplitude_rad", "duration_s"]


def _field_names(model: type[BaseModel]) -> list[str]:
    return [*model.model_fields, *OTHER_KEYS]


@st.composite
def near_valid(draw: st.DrawFn, model: type[BaseModel]) -> dict[str, Any]:
    """A body with the model's own field names (so validation gets past 'unknown field'), any values."""
    keys = draw(st.lists(st.sampled_from(_field_names(model)), max_size=6, unique=True))
    body = {k: draw(JSONISH) for k in keys}
    if "mode" in model.model_fields or "controller" in model.model_fields:
        body[draw(st.sampled_from([k for k in ("mode", "controller") if k in model.model_fields]))] = draw(
            st.sampled_from(list(PRESETS))
        )
    if "plan" in model.model_fields and draw(st.booleans()):
        plan = {"kind": draw(st.sampled_from(PLAN_KINDS))}
        plan.update(draw(st.dictionaries(st.sampled_from(["duration_s", "steps", "amplitude_rad", "mass_kg",
                                                          "settle_s", "kp_high"]), JSONISH, max_size=3)))  # fmt: skip
        body["plan"] = plan
    if "gains" in model.model_fields and draw(st.booleans()):
        keys = st.sampled_from(["Kp", "Ki", "Kd", "Tf", "Kp_pos", "ratio", "feedback"]) | st.text(max_size=4)
        body["gains"] = draw(st.dictionaries(keys, LEAVES, max_size=3))
    return body


def check_outcome(model: type[BaseModel], body: Any) -> None:
    try:
        validated = model.model_validate(body)
    except ValidationError as exc:
        message = validation_message(exc)
        assert "\n" not in message and message.split(":", 1)[0], message
        strict_json({"detail": message, "errors": jsonable_errors(exc.errors())})
        return
    strict_json(validated.model_dump(mode="json"))  # no inf or NaN got through
    gains = getattr(validated, "gains", None)
    mode = getattr(validated, "mode", None) or getattr(validated, "controller", None)
    if gains and mode:  # what the routes do next: the preset's gains with these, validated
        try:
            resolve(mode, gains)
        except ValueError as exc:
            assert "\n" not in str(exc)
            strict_json(str(exc))


@pytest.mark.parametrize("model", REQUEST_MODELS, ids=lambda m: m.__name__)
@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_any_body_gives_a_model_or_a_reportable_error(model: type[BaseModel], data: st.DataObject) -> None:
    body = data.draw(st.one_of(JSONISH, near_valid(model)))
    check_outcome(model, body)
    # The same body as the text a client sends (1e400 and NaN as JSON texts the parser reads).
    text = json.dumps(body, allow_nan=True).replace("Infinity", "1e400")
    try:
        model.model_validate_json(text)
    except ValidationError as exc:
        strict_json({"detail": validation_message(exc), "errors": jsonable_errors(exc.errors())})


@pytest.mark.parametrize(
    ("model", "body", "field"),
    [
        (schemas.GainsUpdate, {"mode": "pid", "gains": {"Kp": True}}, "gains.Kp"),
        (schemas.GainsUpdate, {"mode": "pid", "gains": {"Kp": 0.4}, "force": "yes"}, "force"),
        (schemas.PlantUpdate, {"T_C": True}, "T_C"),
        (schemas.SetpointUpdate, {"angle_rad": False}, "angle_rad"),
        (schemas.AnalysisRequest, {"mode": "pid", "plant": {"J": True}}, "plant.J"),
        (schemas.ExperimentCreate, {"plan": {"kind": "sine", "amplitude_rad": True}, "controller": "pid"},
         "plan.amplitude_rad"),
        (schemas.SweepCreate, {"controller": "pid", "grid": ["Kp=0:1:3"], "random": True}, "random"),
    ],
)  # fmt: skip
def test_bools_are_not_numbers(model: type[BaseModel], body: dict[str, Any], field: str) -> None:
    with pytest.raises(ValidationError) as exc:
        model.model_validate(body)
    assert validation_message(exc.value, tags=PLAN_KINDS).startswith(f"{field}: ")


PLAN_MODELS = [StepPlan, SinePlan, LoadPlan, TorqueStepPlan, OpenLoopStepPlan, CriticalGainPlan, RelayPlan]
GAINS_MODELS = sorted({s.gains for s in LAWS.values()}, key=lambda m: m.__name__)
BOUNDED_MODELS = [*GAINS_MODELS, JointParams, PlantParams, *PLAN_MODELS]


@pytest.mark.parametrize("model", BOUNDED_MODELS, ids=lambda m: m.__name__)
def test_every_number_of_the_gains_models_and_plans_is_bounded_and_strict(model: type[BaseModel]) -> None:
    for name, field in model.model_fields.items():
        if name in ("feedback", "kind", "steps"):  # a text, a tag, a list checked item by item
            continue
        lo, hi = field_bounds(field).closed()
        assert math.isfinite(lo) and math.isfinite(hi), f"{model.__name__}.{name}: needs finite bounds"
        with pytest.raises(ValidationError):
            model.model_validate({name: True})


# -- what passes the models: the analysis of any valid model with any valid gains ------------


def within(model: type[BaseModel], skip: tuple[str, ...] = ()) -> st.SearchStrategy[dict[str, Any]]:
    """Any subset of the model's fields, each anywhere in its range (hypothesis favours the edges)."""
    fields: dict[str, st.SearchStrategy[Any]] = {}
    for name, field in model.model_fields.items():
        if name in skip:
            continue
        lo, hi = field_bounds(field).closed()
        fields[name] = st.integers(int(lo), int(hi)) if field.annotation is int else st.floats(lo, hi, allow_nan=False)
    return st.fixed_dictionaries({}, optional=fields)


ANALYSED = ["pid", "pi-mbpi", "pi-pi", "p-only", "torque"]


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), mode=st.sampled_from(ANALYSED))
def test_any_valid_model_and_gains_give_an_analysis_or_a_reportable_error(mode: str, data: st.DataObject) -> None:
    model = JointParams.model_validate(data.draw(within(JointParams)))
    gains = data.draw(within(LAWS[PRESETS[mode].law].gains, skip=("feedback",)))
    try:
        result = AnalysisPublic.model_validate(json_safe(run_analysis(analyze, mode, gains, model)))
    except ValidationError:
        raise  # the wire type does not hold what the analysis says: a drift, not an input's fault
    except ANALYSIS_ERRORS:
        return  # the route's 422 naming the fields (or the gate's "no verdict")
    strict_json(result.model_dump(mode="json"))
    if result.stable is not None:
        StabilityPublic.model_validate(result.model_dump(include=set(StabilityPublic.model_fields)))


# -- the answers: a run's metrics as the wire type holds them --------------------------------


@pytest.mark.parametrize(
    ("plan", "controller"),
    [
        (StepPlan(duration_s=1.0, steps=[(0.2, 0.2)]), "pi-mbpi"),
        (SinePlan(duration_s=2.0), "pid-zn"),
        (LoadPlan(duration_s=1.0, steps=[(0.2, 0.2)]), "pi-mbpi"),
        (TorqueStepPlan(duration_s=1.0, steps=[(0.2, 1.0)]), "torque"),
        (OpenLoopStepPlan(duration_s=0.5), "off"),
        (RelayPlan(duration_s=3.0, settle_s=1.0), "pid"),
        (CriticalGainPlan(iterations=4), "p-only"),  # the fewest: 6 runs
    ],
    ids=lambda x: getattr(x, "kind", x),
)
def test_every_plans_metrics_are_what_the_wire_type_says(plan: Any, controller: str) -> None:
    """RunMetrics names every key a plan's metrics have (extra keys would reach the panel untyped)."""
    from app.experiments.service import run_experiment

    metrics = run_experiment(plan, controller, save=False).metrics
    assert tuple(metrics) == run_metric_keys(plan.kind)  # the one table says what a run of this plan has
    typed = schemas.RunMetrics.model_validate(metrics)
    assert typed.model_extra == {}, f"RunMetrics lacks {sorted(typed.model_extra or {})}"
    for segment in typed.segments:
        assert segment.model_extra == {}, f"SegmentMetrics lacks {sorted(segment.model_extra or {})}"
    strict_json(typed.model_dump(mode="json"))


def test_the_wire_type_has_a_field_for_every_metric_of_the_table_and_no_other() -> None:
    """RunMetrics copies the plans' metric keys (each plan class's metric_unit and own_metrics): a
    metric added there needs a field."""
    assert set(schemas.RunMetrics.model_fields) == set(all_metric_keys())


def test_a_relay_run_without_a_cycle_has_every_key_of_its_table() -> None:
    """No oscillation found (a flat run): the relay keys are all there, null, as for every metric."""
    data = np.zeros((12_000, N_CHANNELS))
    data[:, K_T] = np.arange(12_000) / 2000.0
    metrics = RelayPlan().metrics(data)
    assert tuple(metrics) == run_metric_keys("relay") and metrics["relay_cycles"] == 0 and metrics["K_crit"] is None


@pytest.mark.parametrize("gains_model", GAINS_MODELS)
def test_the_loops_mailbox_check_and_the_models_agree_on_every_gains_bounds(gains_model: type[BaseModel]) -> None:
    """A gain the models accept the loop applies; one past its bound both refuse (REST, CLI, loop)."""
    from app.rt.commands import gains_ok, pack_gains

    payload = np.zeros(2 * N_GAINS)
    for name, field in gains_model.model_fields.items():
        if name == "feedback":
            continue
        lo, hi = field_bounds(field).closed()
        past = math.nextafter(hi, math.inf) if field.annotation is float else hi + 1
        for value, ok in ((lo, True), (hi, True), (past, False)):
            pack_gains({name: value}, payload)
            assert gains_ok(payload) is ok, (gains_model.__name__, name, value)
            try:
                gains_model.model_validate({name: value})
                accepted = True
            except ValidationError:
                accepted = False
            assert accepted is ok, (gains_model.__name__, name, value)


def test_resolve_refuses_booleans_as_gains() -> None:
    """What `--set Kp=true` gives the CLI: resolve's ValueError, not Kp 1.0."""
    with pytest.raises(ValueError, match=r"^Kp: Input should be a valid number"):
        resolve("pid", {"Kp": True})
    with pytest.raises(ValueError, match=r"^ratio: Input should be a valid integer"):
        resolve("pi-mbpi", {"ratio": True})
