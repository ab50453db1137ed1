"""Request and response models of the REST API (pydantic v2, units in the field names).

Schemas in families, after the FastAPI full-stack template: what a client sends
(`…Update`, `…Create`) and what the server answers (`…Public`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, StrictBool
from pydantic_core import PydanticCustomError

from app.analysis import Identification, RuleGains, SampledStability, UltimateGain
from app.analysis.stability import ComplexPair
from app.control.gains import Offer
from app.control.laws import TAU_LIMIT_MAX_NM
from app.experiments.plans import Plan, SinePlan
from app.experiments.request import FORCE_DESCRIPTION, ControllerName, Gains, StrictIn
from app.experiments.request import ExperimentCreate as ExperimentCreate  # a request of this API, made in app
from app.experiments.runfile import RUN_ID_PATTERN
from app.ident.profiles import RIG_PATTERN, CalibrationProfile
from app.studies.choices import EXECUTOR_RULE, MAX_POINTS, parse_executor
from app.units import annotate_properties, unit_of
from drivers.params import Count, JointParams, Real

GainValue = int | float | str
"""A gain as the server reports it (ratio is an int, feedback a text)."""


InModel = StrictIn


class OutModel(BaseModel):
    """Every answer. A field with a default is always sent, so the schema calls it required: the
    generated types then need no `?? default` on an answer, while a request leaves defaults out."""

    model_config = ConfigDict(json_schema_serialization_defaults_required=True, json_schema_extra=annotate_properties)


class Trip(OutModel):
    cause: str = Field(description="The fault latched: sensor-timeout, driver-error, angle-limit, estop, ...")
    t_s: float = Field(description="When, in the loop's time (s).")
    detail: str | None = Field(
        None,
        description="What the check saw, with its threshold, or the driver's own "
        "words (null for the moment, under 0.1 s, before the loop has described it).",
    )


class HealthPublic(OutModel):
    status: Literal["ok", "degraded", "down"]
    version: str
    control_alive: bool
    control_pid: int | None
    heartbeat_age_s: float | None
    driver: str | None
    simulated: bool | None
    angle_limit_rad: float | None = Field(None, description="The joint's limit: set-points lie within ±this.")
    timing: dict[str, float] = Field(default_factory=dict, description="Loop timing statistics (µs, counts).")


class EstimatePublic(OutModel):
    """The adaptive PI-MBPI's online estimate, against the model in force."""

    A_ratio: float = Field(description="A r² estimated over the model's (1: the model in force).")
    A_r2_nm_per_rad: float = Field(description="A r² estimated, N·m/rad.")
    model_A_r2_nm_per_rad: float = Field(description="A r² of the model in force, N·m/rad.")
    friction_nm: float = Field(description="The tube's friction level estimated, N·m.")
    updates: int = Field(description="Estimator updates since the law started (it holds while the joint rests).")


class RigJointPublic(OutModel):
    name: str = Field(description="The joint's name (\"\": the testbed's one joint when no rig was named).")
    angle_limit_rad: float = Field(description="Its angle limit as the loop holds it (its limits less the margin).")
    dp_max_kgcm2: float = Field(description="Its Δp command limit.")


class RigPublic(OutModel):
    name: str | None = Field(description="The rig's name (null: none was named, the testbed's one joint).")
    joints: list[RigJointPublic] = Field(description="Its joints in order; `?joint=NAME` addresses one.")
    description: dict[str, Any] | None = Field(description="The rig as its file says it (null: none named).")


class JointStatePublic(OutModel):
    name: str = Field(description="The joint's name (`?joint=` addresses it).")
    mode: str = Field(description="Its active controller (preset name).")
    law: str
    reference_rad: float
    load_kg: float


class StatePublic(OutModel):
    t_s: float
    joint: str = Field("", description='The joint this state is of (`?joint=`; "": the testbed\'s one joint).')
    mode: str = Field(description="The active controller (preset name).")
    law: str
    angle_rad: float
    velocity_rad_s: float
    reference_rad: float
    dp_cmd_kgcm2: float
    p1_kgcm2: float
    p2_kgcm2: float
    torque_est_nm: float
    torque_meas_nm: float
    torque_ref_nm: float
    inertia_kgm2: float
    load_kg: float
    trip: Trip | None
    plan_active: bool
    estimate: EstimatePublic | None = Field(description="The adaptive law's estimate; null under any other law.")
    joints: list[JointStatePublic] = Field(
        default_factory=list,
        description="Every joint of the rig, in order: its controller and reference (the sample's fields: `joint`'s).",
    )


class PresetPublic(OutModel):
    name: ControllerName
    law: str
    description: str
    defaults: dict[str, GainValue]
    offered: list[Offer] = Field(description="Where the interfaces offer it: the mode switch, the launcher, a sweep.")
    units: dict[str, str] = Field(description="Each gain's unit (app/units.py).")


class ControllerPublic(OutModel):
    mode: ControllerName
    law: str
    gains: dict[str, GainValue] = Field(description="The active controller's gains.")
    all_gains: dict[str, dict[str, GainValue]] = Field(description="Every controller's current gains.")
    presets: list[PresetPublic]


class ModeUpdate(InModel):
    mode: ControllerName


class GainsUpdate(InModel):
    mode: ControllerName
    gains: Gains
    force: StrictBool = Field(False, description=FORCE_DESCRIPTION)


class AnalysisRequest(InModel):
    mode: ControllerName
    gains: Gains = Field(default_factory=dict)
    plant: dict[str, Real] = Field(
        default_factory=dict,
        max_length=32,
        description="Model parameters to analyse with (A, B, J, T_C, ...), each within its range (JointParams).",
    )


class EstimatePoint(OutModel):
    """The sampled loop with the adaptive law's estimate frozen at one point of its range."""

    A_ratio: float = Field(description="The estimate's A r² over the model's.")
    spectral_radius: float
    stable: bool


class EstimateRange(OutModel):
    """Which loop the adaptive law's verdict checks: the cascade with the estimate frozen anywhere in
    its admissible range (a grid over it), the model in force as the plant; stable only if at every point."""

    loop: str
    spread: float
    points: list[EstimatePoint]


class StabilityPublic(OutModel):
    """The verdict on a controller's linear loop (app.analysis): the cascade's Hurwitz minors, or the
    PID's poles and margins, the torque loop's poles; and the loop as sampled (the tick, the
    cascade's outer hold `ratio`, the velocity observer `Tv`). `stable` only when both analyses
    say so. Fields the law's analysis has not are null; a null margin is infinite."""

    stable: bool
    poles: list[ComplexPair]
    damping_min: float | None
    char_poly: list[float] | None = None
    hurwitz_minors: list[float] | None = None
    gain_margin: float | None = None
    gain_margin_db: float | None = None
    phase_margin_deg: float | None = None
    crossover_rad_s: float | None = None
    phase_crossover_rad_s: float | None = None
    sampled: SampledStability | None = None
    estimate_range: EstimateRange | None = Field(
        None, description="The adaptive law's: the estimate's admissible range the sampled loop was judged over."
    )


class AnalysisPublic(StabilityPublic, Identification):  # StabilityPublic is an OutModel
    """What `POST /api/analysis` (and `softarm analyze`) report: the model's numbers (eqs. 6–8), the
    tuning rules, and the verdict on the gains (its fields null for a law without a linear loop)."""

    model_config = ConfigDict(frozen=True, extra="forbid", json_schema_serialization_defaults_required=True)

    controller: str
    law: str
    gains: dict[str, GainValue]
    model: JointParams
    ultimate_gain_linear: UltimateGain
    tuning: dict[str, RuleGains]
    stable: bool | None = None  # type: ignore[assignment]
    poles: list[ComplexPair] = Field(default_factory=list)
    damping_min: float | None = None


class GateRefusal(OutModel):
    """A 409's detail when gains on their way to the loop fail the stability gate."""

    message: str
    controller: str = Field(description="The controller (preset) judged: the gate names which one it refused.")
    analysis: StabilityPublic | None = Field(description="The verdict; null when the analysis found none.")


class AppliedPublic(OutModel):
    applied: bool
    mode: str
    gains: dict[str, GainValue]
    applied_t_s: float = Field(description="Loop time at which the loop applied it, s.")
    applied_utc: str
    analysis: StabilityPublic | None = Field(None, description="The stability gate's verdict (null: none).")


class SetpointUpdate(InModel):
    angle_rad: Real | None = Field(None, ge=-math.pi, le=math.pi, description="Within the joint's limits.")
    torque_nm: Real | None = Field(None, ge=-TAU_LIMIT_MAX_NM, le=TAU_LIMIT_MAX_NM,
                                   description="Within the torque loop's tau_limit (torque mode).")  # fmt: skip


class ExperimentPublic(OutModel):
    run_id: str | None
    active: bool
    status: str
    plan: Plan | None = None
    controller: str | None = None
    t_s: float = Field(0.0, description="Plan time reached (an aborted run: where it stopped), s.")
    duration_s: float = 0.0
    progress: float = Field(0.0, description="t_s / duration_s.")
    joint: str = Field("", description="The rig's joint the plan targets (\"\": the testbed's one joint).")


class PlantUpdate(InModel):
    load_kg: Real | None = Field(None, ge=0.0, le=5.0)
    T_C: Real | None = Field(None, ge=1e-3, le=5.0)
    hysteresis: Real | None = Field(None, ge=0.0, le=5.0)


class LeaseCreate(InModel):
    holder: str = Field(min_length=1, max_length=64)
    force: StrictBool = False


class LeasePublic(OutModel):
    lease_id: str
    holder: str
    expires_s: float


class LeaseStatus(OutModel):
    held: bool
    holder: str | None = None
    expires_s: float | None = None


class SegmentMetrics(OutModel):
    """One step segment's metrics (app.experiments.metrics); the error keys end in the run's unit."""

    model_config = ConfigDict(extra="allow", json_schema_serialization_defaults_required=True)

    t_start_s: float
    target: float | None = None
    rise_time_s: float | None = None
    overshoot_pct: float | None = None
    settling_time_s: float | None = None
    iae: float | None = None
    steady_state_error_rad: float | None = None
    max_abs_error_rad: float | None = None
    steady_state_error_nm: float | None = None
    max_abs_error_nm: float | None = None


class RunMetrics(OutModel):
    """A run's metrics: the common ones (app.experiments.metrics, errors in rad, or N·m for a
    torque run) and the plan's own (T_T, T_L/T_A/K, K_crit/T_crit and the ZN gains). Null where a
    metric does not apply; a catalog from another version may carry more keys."""

    model_config = ConfigDict(extra="allow", json_schema_serialization_defaults_required=True)

    iae: float | None = None
    ise: float | None = None
    itae: float | None = None
    max_abs_error_rad: float | None = None
    rms_error_rad: float | None = None
    steady_state_error_rad: float | None = None
    max_abs_error_nm: float | None = None
    rms_error_nm: float | None = None
    steady_state_error_nm: float | None = None
    saturation_fraction: float | None = None
    dp_chatter_kgcm2: float | None = None
    rise_time_s: float | None = None
    overshoot_pct: float | None = None
    settling_time_s: float | None = None
    segments: list[SegmentMetrics] = Field(default_factory=list)
    phase_lag_deg: float | None = None
    delay_s: float | None = None
    amplitude_ratio: float | None = None
    T_T_s: float | None = None
    T_T_per_step_s: list[float | None] | None = None
    t90_per_step_s: list[float | None] | None = None
    torque_model_error_rms_nm: float | None = None
    T_L_s: float | None = None
    T_A_s: float | None = None
    TL_over_TA: float | None = None
    K_rad_per_kgcm2: float | None = None
    K_crit: float | None = None
    T_crit_s: float | None = None
    trials: int | None = None
    zn_gains: dict[str, float] | None = None
    relay_amplitude_rad: float | None = None
    relay_dp_kgcm2: float | None = None
    relay_cycles: int | None = None
    joints: dict[str, RunMetrics] | None = Field(None, description="A rig's run: every joint's metrics, by its name.")
    zn_pid: dict[str, float] | None = None
    zn_pi: dict[str, float] | None = None
    angle_peak_rad: float | None = None
    angle_std_rad: float | None = None
    dp_peak_kgcm2: float | None = None
    dp_std_kgcm2: float | None = None


class RunPublic(OutModel):
    run_id: str
    started_utc: str
    plan_kind: str
    controller: str
    status: str
    duration_s: float | None
    seed: int | None
    campaign_id: str | None = Field(None, description="The campaign whose queue ran it.")
    campaign_item: int | None = Field(None, description="Its item in the campaign (from 0).")
    rig: str | None = Field(None, description="The rig it ran on (null: a run of one joint).")
    joint: str | None = Field(None, description="The rig's joint its signals are (the plan's target).")
    metrics: RunMetrics
    meta: dict[str, Any] | None = None


class RunSignals(OutModel):
    run_id: str
    n: int
    decimated: bool
    channels: dict[str, list[float | None]] = Field(description="t_s and the asked channels, equal lengths.")


class AuditEntry(OutModel):
    id: int
    utc: str
    who: str
    action: str
    request: Any
    outcome: str
    detail: str


class Ok(OutModel):
    ok: bool = True
    detail: str = ""


def _executor(text: str) -> str:
    """`local` or `dask://HOST:PORT` (app.studies.choices.parse_executor: the CLI's rule too)."""
    try:
        parse_executor(text)
    except ValueError:
        raise PydanticCustomError("executor", EXECUTOR_RULE) from None
    return text


Executor = Annotated[str, Field(max_length=300), AfterValidator(_executor)]


class SweepCreate(InModel):
    """A sweep: simulated points in a child process, never the live loop, so its gains pass no
    stability gate; every value is bounded all the same (each gain, plant key and count)."""

    controller: ControllerName
    plan: Plan = Field(default_factory=SinePlan, description="The plan every point runs.")
    grid: list[Annotated[str, Field(max_length=256)]] = Field(
        min_length=1, max_length=8, description="Axes: KEY=START:STOP:N or KEY=a,b,c."
    )
    random: Count | None = Field(None, ge=1, le=MAX_POINTS, description="Sample this many points in the ranges.")
    seed: Count = Field(0, ge=0, le=2**32 - 1, description="Seed of the random sample.")
    gains: dict[str, Real] = Field(default_factory=dict, max_length=32, description="Fixed gains for every point.")
    analysis: StrictBool = Field(False, description="Also the Hurwitz verdict on each point's plant.")
    executor: Executor = Field("local", description="local (the server's CPUs, never the loop's) or dask://HOST:PORT.")
    rig: str | None = Field(
        None,
        pattern=r"^[a-z][a-z0-9_-]{0,31}$",
        description="A rig by name (softarm rigs: shipped, or the lab's in the data directory): each point on its "
        "joint's plant, the controller on its model (null: the paper's joint).",
    )
    joint: str | None = Field(
        None, pattern=r"^[a-z][a-z0-9_-]{0,31}$", description="The rig's joint (its first by default)."
    )


class SweepAxes(OutModel):
    """What was swept: the grid texts, or a random sample of that many points in their ranges."""

    model_config = ConfigDict(extra="allow", json_schema_serialization_defaults_required=True)

    grid: list[str] = Field(default_factory=list)
    random: int | None = None
    seed: int = 0


class SweepDoc(OutModel):
    """A finished sweep's `sweep.json`: what was swept, how, and how long it took."""

    model_config = ConfigDict(extra="allow", json_schema_serialization_defaults_required=True)

    sweep_id: str
    started_utc: str | None = None
    finished_utc: str | None = None
    study: dict[str, Any] = Field(default_factory=dict)
    spec: SweepAxes = Field(default_factory=SweepAxes)
    executor: str | None = None
    points: int
    wall_s: float
    per_point_ms: float | None = None


class SweepAxisPublic(OutModel):
    """A key a sweep of the controller can span, with a range to start from (START:STOP:N)."""

    key: str
    kind: Literal["plant", "gain"]
    label: str
    unit: str
    start: float
    stop: float
    n: int


class SweepSummary(OutModel):
    """A finished sweep's summary as JSON: its columns, and one row per point."""

    sweep_id: str
    columns: list[str]
    rows: list[dict[str, float | bool | str | None]]


class SweepPublic(OutModel):
    sweep_id: str
    status: Literal["running", "completed", "failed"]
    points: int | None = None
    detail: str = ""
    wall_s: float | None = None
    summary_url: str | None = None
    spec: SweepDoc | None = None


class ErrorPublic(OutModel):
    """Every error: `detail` names the field and what is allowed, or the conflict."""

    detail: str | GateRefusal
    errors: list[dict[str, Any]] | None = Field(None, description="On 422: every invalid field.")


def _err(description: str) -> dict[str, Any]:
    return {"model": ErrorPublic, "description": description}


ERRORS: dict[int | str, dict[str, Any]] = {
    401: _err("Token missing or wrong."),
    403: _err("A command without the current control lease (X-Lease)."),
    404: _err("No such run."),
    409: _err("A conflict: tripped, a run in progress, unstable gains, the lease held by another."),
    422: _err("Invalid input; `detail` names the field and what is allowed."),
    503: _err("The control process is down."),
}


class CalibrationSummary(OutModel):
    """A calibration profile as a listing shows it (GET /api/calibrations)."""

    id: str
    rig: str
    created_utc: str
    software_version: str
    runs: list[str]
    fit_pct: dict[str, float | None]
    validation_fit_pct: dict[str, float | None] | None
    path: str


class FitCurvePublic(OutModel):
    """One run measured against a profile's model (the model driven by the run's recorded Δp
    command), every trace decimated alike to a plot's worth of samples."""

    run_id: str
    role: Literal["fit", "validation"] = Field(description="A run the model was fitted on, or one held out.")
    plan_kind: str
    fit_pct: dict[str, float | None] = Field(description="NRMSE fit % of this run alone, per channel.")
    t_s: list[float] = Field(description="Time from the run's start, s.")
    angle_rad: list[float | None] = Field(description="Measured; null where not finite.")
    angle_model_rad: list[float | None] = Field(description="The model's; null where it diverged.")
    dp_kgcm2: list[float | None] = Field(description="The measured Δp, (p₂ − p₁)/2.")
    dp_model_kgcm2: list[float | None]


class CalibrationFit(OutModel):
    """A profile's model against each of its runs as they are recorded now (GET /api/calibrations/{id}/fit)."""

    profile_id: str
    runs: list[FitCurvePublic]
    missing: list[str] = Field(description="One line per run of the profile that can no longer be read, and why.")
    static_map: dict[str, Any] | None = Field(description="The static characteristic, if the profile has one.")


class CalibrationInForce(OutModel):
    """The controller-side model the control process runs on, and the profile it came from (None:
    the model it started with, the paper's unless `--calibration`)."""

    calibration: str | None
    model: dict[str, float]


class CalibrationSet(InModel):
    """Put a calibration profile's model in force (null: back to the paper's model)."""

    profile_id: str | None = Field(pattern=RUN_ID_PATTERN, description="A profile id (GET /api/calibrations).")
    force: StrictBool = Field(False, description="Apply even when the analysis finds the controllers unstable on it.")


class CalibrationSequenceCreate(InModel):
    """Run the identification sequence live, fit, save a profile (and put it in force with apply)."""

    rig: str = Field("rig", pattern=RIG_PATTERN, description="The rig's name in the profile.")
    apply: StrictBool = Field(False, description="Put the new profile in force (through the stability gate).")
    quick: StrictBool = Field(False, description="A short sequence (about 20 s of rig time), not the full one (85 s).")


class CalibrationProfilePublic(CalibrationProfile):
    """A profile as GET /api/calibrations/{id} answers it: the file's content and each parameter's unit."""

    units: dict[str, str] = Field(default_factory=dict, description='Each parameter\'s unit ("": a pure number).')

    @classmethod
    def of(cls, profile: CalibrationProfile) -> CalibrationProfilePublic:
        return cls(**dict(profile), units=param_units(profile.params))


def param_units(params: Mapping[str, Any]) -> dict[str, str]:
    """The units of identified parameters by name (app.units, which reads drivers.params.PARAM_UNITS)."""
    return {name: unit_of(name) for name in params}


class CalibrationJobPublic(OutModel):
    """Where the identification sequence is; at the end the profile and identify's answer, or the error."""

    status: Literal["idle", "running", "completed", "failed", "aborted"]
    stage: str
    step: int
    steps: int
    progress: float
    run_ids: list[str]
    profile_id: str | None
    result: dict[str, Any] | None = Field(description="identify's answer; its `units`: each parameter's unit.")
    error: str | None
    applied: bool
    rig: str
    quick: bool
    holder: str | None
    joint: str = Field("", description="The rig's joint it calibrates (\"\": the testbed's one joint).")


class QueueEntryPublic(OutModel):
    """One run a campaign asked for: where it is in the queue and how it went."""

    entry_id: int
    campaign_id: str
    campaign: str = Field(description="The campaign's name.")
    item: int = Field(description="Its item in the campaign (from 0).")
    repeat: int = Field(description="Which repeat of the item (from 0).")
    repeats: int
    status: Literal["queued", "starting", "running", "completed", "aborted", "failed", "removed"]
    run_id: str | None
    detail: str | None = Field(description="Why it ended as it did (aborted, failed, removed).")
    plan: str
    controller: str
    duration_s: float
    settle_s: float
    queued_utc: str
    started_utc: str | None
    finished_utc: str | None


class QueuePublic(OutModel):
    """The queue: whether it runs, what it waits for, the active entry and what is queued."""

    paused: bool
    stopped: str | None = Field(description="Why it stopped (latched until resume): a trip, an abort, a refusal.")
    status: str = Field(description="What the runner does or waits for, in words.")
    allowed_by: str | None = Field(description="The lease holder the queue runs under besides its own lease.")
    active: QueueEntryPublic | None
    queued: list[QueueEntryPublic]
    eta_s: float = Field(
        description="Wall-clock seconds until the last queued entry ends: its plans and settling in the loop's "
        "time, at the loop's pace (its --speed, or as measured at --speed max)."
    )


class CampaignAdded(OutModel):
    campaign_id: str
    entries: list[QueueEntryPublic]


class CampaignChecked(OutModel):
    """A campaign the server would queue as it stands (POST /api/queue/check): nothing was queued."""

    name: str
    items: int
    runs: int = Field(description="Entries it would queue (items × repeat).")


class CampaignFile(InModel):
    """A campaign file's text as it was picked (YAML or JSON), parsed and checked by the server."""

    text: str = Field(max_length=1_000_000, description="The file's content.")
    filename: str = Field("campaign", max_length=255, description="Its name (in an error, and .json picks JSON).")


class QueueMove(InModel):
    index: int = Field(ge=0, le=100_000, strict=True, description="Its place among the queued (0: next).")


class CampaignItemSummary(OutModel):
    """An item's runs: their statuses, and each headline metric as mean and spread over the completed."""

    item: int
    plan: str
    controller: str
    repeats: int
    runs: list[QueueEntryPublic]
    metrics: dict[str, dict[str, float | int | None]] = Field(
        description="metric → {mean, std, min, max, n} over the completed runs (std null for one)."
    )


class CampaignSummary(OutModel):
    campaign_id: str
    name: str
    added_utc: str
    added_by: str
    entries: dict[str, int] = Field(description="Entries by status.")
    items: list[CampaignItemSummary]


class CampaignListed(OutModel):
    campaign_id: str
    name: str
    added_utc: str
    added_by: str
    entries: dict[str, int]
