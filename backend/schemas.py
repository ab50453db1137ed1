"""Request and response models of the REST API (pydantic v2, units in the field names).

Schemas in families, after the FastAPI full-stack template: what a client sends
(`…Update`, `…Create`) and what the server answers (`…Public`).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from app.control.gains import PRESETS

ControllerName = Literal[tuple(PRESETS)]  # type: ignore[valid-type]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class Trip(BaseModel):
    cause: str
    t_s: float


class HealthPublic(BaseModel):
    status: Literal["ok", "degraded", "down"]
    version: str
    control_alive: bool
    control_pid: int | None
    heartbeat_age_s: float | None
    driver: str | None
    simulated: bool | None
    angle_limit_rad: float | None = Field(None, description="The joint's limit: set-points lie within ±this.")
    timing: dict[str, float] = Field(default_factory=dict, description="Loop timing statistics (µs, counts).")


class StatePublic(BaseModel):
    t_s: float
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


class PresetPublic(BaseModel):
    name: str
    law: str
    description: str
    defaults: dict[str, Any]


class ControllerPublic(BaseModel):
    mode: str
    law: str
    gains: dict[str, Any] = Field(description="The active controller's gains.")
    all_gains: dict[str, dict[str, Any]] = Field(description="Every controller's current gains.")
    presets: list[PresetPublic]


class ModeUpdate(_In):
    mode: ControllerName  # type: ignore[valid-type]


class GainsUpdate(_In):
    mode: ControllerName  # type: ignore[valid-type]
    gains: dict[str, float | str] = Field(description="Gains by key (Kp, Ki, Kd, Kp_pos, ...).")
    force: bool = Field(False, description="Apply even if the stability analysis calls them unstable.")


class AnalysisRequest(_In):
    mode: ControllerName  # type: ignore[valid-type]
    gains: dict[str, float | str] = Field(default_factory=dict)
    plant: dict[str, float] = Field(
        default_factory=dict, description="Model parameters to analyse with (A, B, J, T_C, ...)."
    )


class AppliedPublic(BaseModel):
    applied: bool
    mode: str
    gains: dict[str, Any]
    applied_t_s: float = Field(description="Loop time at which the loop applied it, s.")
    applied_utc: str
    analysis: dict[str, Any] = Field(default_factory=dict)


class SetpointUpdate(_In):
    angle_rad: float | None = None
    torque_nm: float | None = None


class ExperimentCreate(_In):
    plan: dict[str, Any] = Field(description='A plan: {"kind": "step" | "sine" | "load" | ...} and its fields.')
    controller: ControllerName  # type: ignore[valid-type]
    gains: dict[str, float | str] | None = None


class ExperimentPublic(BaseModel):
    run_id: str | None
    active: bool
    status: str
    plan: dict[str, Any] | None = None
    controller: str | None = None
    t_s: float = 0.0
    duration_s: float = 0.0
    progress: float = 0.0


class PlantUpdate(_In):
    load_kg: float | None = Field(None, ge=0.0, le=5.0)
    T_C: float | None = Field(None, gt=0.0, le=5.0)
    hysteresis: float | None = Field(None, ge=0.0, le=5.0)


class LeaseCreate(_In):
    holder: str = Field(min_length=1, max_length=64)
    force: bool = False


class LeasePublic(BaseModel):
    lease_id: str
    holder: str
    expires_s: float


class LeaseStatus(BaseModel):
    held: bool
    holder: str | None = None
    expires_s: float | None = None


class RunPublic(BaseModel):
    run_id: str
    started_utc: str
    plan_kind: str
    controller: str
    status: str
    duration_s: float | None
    seed: int | None
    metrics: dict[str, Any]
    meta: dict[str, Any] | None = None


class RunSignals(BaseModel):
    run_id: str
    n: int
    decimated: bool
    channels: dict[str, list[float | None]] = Field(description="t_s and the asked channels, equal lengths.")


class AuditEntry(BaseModel):
    id: int
    utc: str
    who: str
    action: str
    request: Any
    outcome: str
    detail: str


class Ok(BaseModel):
    ok: bool = True
    detail: str = ""


class SweepCreate(_In):
    controller: ControllerName  # type: ignore[valid-type]
    plan: dict[str, Any] = Field(default_factory=lambda: {"kind": "sine"}, description="The plan every point runs.")
    grid: list[str] = Field(min_length=1, max_length=8, description="Axes: KEY=START:STOP:N or KEY=a,b,c.")
    random: int | None = Field(None, ge=1, le=100_000, description="Sample this many points in the ranges.")
    seed: int = Field(0, ge=0, description="Seed of the random sample.")
    gains: dict[str, float] = Field(default_factory=dict, description="Fixed gains for every point.")
    analysis: bool = Field(False, description="Also the Hurwitz verdict on each point's plant.")
    executor: str = Field("local", pattern=r"^(local|dask://[A-Za-z0-9._-]+:[0-9]{1,5})$",
                          description="local (the server's CPUs, never the loop's) or dask://HOST:PORT.")  # fmt: skip


class SweepPublic(BaseModel):
    sweep_id: str
    status: Literal["running", "completed", "failed"]
    points: int | None = None
    detail: str = ""
    wall_s: float | None = None
    summary_url: str | None = None
    spec: dict[str, Any] | None = None


class ErrorPublic(BaseModel):
    """Every error: `detail` names the field and what is allowed, or the conflict."""

    detail: str | dict[str, Any]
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
