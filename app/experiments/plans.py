"""Experiments as plans: validated data that an engine runs headless or live (bluesky's idea).

Every field defaults to the paper's values, so `{"kind": "sine"}` alone is a valid plan.
A plan knows its reference trajectory and its events; the runner knows nothing of kinds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import lru_cache
from typing import Annotated, Any, ClassVar, Literal, Self, get_args

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, field_validator, model_validator
from pydantic_core import InitErrorDetails, PydanticCustomError

from app.analysis.relay import relay_estimate
from app.channels import K_ANGLE, K_DP, K_REF, K_T, K_TAU_EST, K_TAU_MEAS, K_TAU_REF, TICK_HZ
from app.control.gains import PRESETS
from app.control.laws import LAWS, P_MAX
from app.control.layout import N_REF, Law
from app.errors import validation_message
from app.experiments.metrics import (
    CRITICAL_GAIN_KEYS,
    EXCITATION_KEYS,
    JOINTS_KEY,
    NON_SCALAR_KEYS,
    OPEN_LOOP_STEP_KEYS,
    RELAY_KEYS,
    TORQUE_STEP_KEYS,
    compute_metrics,
    excitation_metrics,
    metric_keys,
    open_loop_step_metrics,
    torque_step_metrics,
)
from app.experiments.program import (
    MAX_LOAD_KG,
    MAX_PATH_WORDS,
    MAX_STEPS,
    MIN_SEGMENT_S,
    N_PROGRAM_OUT,
    OUT_DP,
    Prog,
    ProgKind,
    angle_extent_rad,
    new_program,
    path_size,
    plan_law,
    reference_table,
    set_multisine,
    set_path,
    set_steps,
)
from app.names import MAX_DURATION_S, MIN_DURATION_S, PLAN_KINDS, check_names
from app.paper import PAPER
from app.units import annotate_properties
from drivers.params import DP_LIMIT_KGCM2, Count, Real

MetricUnit = Literal["rad", "nm"]

# Numbers are strict (`true` is no 1.0) and every one bounded, so no plan carries a value the
# compiled program cannot hold; a step's target is an angle (±ANGLE_BOUND_RAD) or a torque (±50 N·m).
ANGLE_BOUND_RAD = 1.5
"""Every plan's reference angle (and clamp angle) stays within ±this: the joint limits (±1.658 rad
for the paper's joint) less a margin. The loop also checks a plan against its own rig's limits."""
Duration = Annotated[
    Real,
    Field(ge=MIN_DURATION_S, le=MAX_DURATION_S, allow_inf_nan=False,
          description="Run length, s: at least one outer-loop tick (0.005 s), at most an hour."),
]  # fmt: skip
At = Annotated[Real, Field(ge=0.0, le=MAX_DURATION_S, allow_inf_nan=False)]
StepList = list[tuple[At, Annotated[Real, Field(ge=-50.0, le=50.0, allow_inf_nan=False)]]]


class _Plan(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, json_schema_extra=annotate_properties)

    duration_s: Duration = 8.0

    angle_fields: ClassVar[tuple[str, ...]] = ()
    """The fields that set the reference angle (the first is named when it would leave the limits)."""
    metric_unit: ClassVar[MetricUnit | None] = "rad"
    """The unit of the tracking metrics a run of this plan has (its errors in rad, or N·m for a
    torque run); None: it tracks no reference, and has none."""
    own_metrics: ClassVar[tuple[str, ...]] = ()
    """The metrics only this plan's runs have, after the tracking ones."""

    @classmethod
    def metric_keys(cls) -> tuple[str, ...]:
        """Every key a run of this plan has in its metrics, in order: what the wire type, the
        catalog's and a sweep's columns and the CLI's --sort follow from."""
        return (*(metric_keys(cls.metric_unit) if cls.metric_unit else ()), *cls.own_metrics)

    def metrics(self, data: npt.NDArray[np.float64], dp_max_kgcm2: float = DP_LIMIT_KGCM2) -> dict[str, Any]:
        """The metrics of a run of this plan from its samples (rows of app.channels, t_s from the
        run's start): one implementation for headless runs, live runs and the report."""
        return tracking_metrics(data, dp_max_kgcm2, self.step_times_s(), self.sine_omega_rad_s())

    @model_validator(mode="after")
    def _reference_within_the_bound(self) -> Self:
        """However the fields combine (a sine's offset and amplitude), the reference stays within ±ANGLE_BOUND_RAD."""
        problem = self.limits_error(ANGLE_BOUND_RAD, "the joint limits less a margin")
        if problem is not None:
            field, message = problem
            error = InitErrorDetails(type=PydanticCustomError("value_error", "{message}", {"message": message}),
                                     loc=(field,), input=getattr(self, field))  # fmt: skip
            raise ValidationError.from_exception_data(type(self).__name__, [error])  # located at the field
        return self

    def limits_error(self, limit_rad: float, why: str) -> tuple[str, str] | None:
        """Where the reference angle would leave ±limit_rad: (the field that sets it, one line), or None."""
        extent = angle_extent_rad(self.program())
        if extent <= limit_rad:
            return None
        fields = self.angle_fields or ("kind",)
        also = f" (set by {' and '.join(fields)})" if len(fields) > 1 else ""
        return fields[0], (f"the reference angle reaches ±{extent:.4g} rad{also}; "
                           f"it must stay within ±{limit_rad:.4g} rad ({why})")  # fmt: skip

    def program(self) -> npt.NDArray[np.float64]:
        """The plan as the compiled reference program (app.experiments.program)."""
        return new_program(ProgKind.HOLD, self.duration_s)

    def reference(self, t_s: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """The reference at each time: columns R_ANGLE, R_VEL, R_ACC, R_JERK, R_TORQUE."""
        return self._table(t_s)[:, :N_REF]

    def _table(self, t_s: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        out = np.empty((t_s.size, N_PROGRAM_OUT))
        reference_table(self.program(), np.ascontiguousarray(t_s, dtype=np.float64), out)
        return out

    def step_times_s(self) -> tuple[float, ...]:
        """Times of the reference steps, for the per-segment step metrics."""
        return ()

    def sine_omega_rad_s(self) -> float | None:
        return None


def _check_steps(steps: StepList) -> StepList:
    if not steps:
        raise ValueError("needs at least one (time_s, target) step")
    if len(steps) > MAX_STEPS:
        raise ValueError(f"at most {MAX_STEPS} steps")
    times = [s[0] for s in steps]
    if times != sorted(times):
        raise ValueError("step times must increase")
    return steps


class _StepsPlan(_Plan):
    """A plan whose reference is a list of (time_s, value) steps, measured per step."""

    steps: StepList

    _validate_steps = field_validator("steps")(_check_steps)

    def step_times_s(self) -> tuple[float, ...]:
        return tuple(t for t, _ in self.steps if t < self.duration_s)


class StepPlan(_StepsPlan):
    """Experiment (a): reference steps (time_s, angle_rad); three steps as in Fig. 12."""

    kind: Literal["step"] = "step"
    steps: StepList = Field(default=[(0.5, 0.4), (3.0, -0.4), (5.5, 0.0)], description="(time_s, angle_rad) pairs.",
                            json_schema_extra={"x-unit": "t (s) : angle (rad)"})  # fmt: skip
    initial_rad: Real = Field(0.0, ge=-ANGLE_BOUND_RAD, le=ANGLE_BOUND_RAD, allow_inf_nan=False)
    angle_fields: ClassVar[tuple[str, ...]] = ("steps", "initial_rad")

    def program(self) -> npt.NDArray[np.float64]:
        prog = new_program(ProgKind.ANGLE_STEPS, self.duration_s)
        set_steps(prog, list(self.steps), self.initial_rad)
        return prog


class SinePlan(_Plan):
    """Experiment (b): f(t) = amplitude · sin(ω t), 0.15 sin(2t) rad for 10 s by default."""

    kind: Literal["sine"] = "sine"
    duration_s: Duration = 10.0
    amplitude_rad: Real = Field(PAPER.sine_amplitude_rad.value, gt=0.0, le=ANGLE_BOUND_RAD, allow_inf_nan=False)
    omega_rad_s: Real = Field(PAPER.sine_omega_rad_s.value, gt=0.0, le=200.0, allow_inf_nan=False)
    offset_rad: Real = Field(0.0, ge=-1.0, le=1.0, allow_inf_nan=False,
                             description="Centre of the sine, rad (|offset_rad| + amplitude_rad ≤ 1.5).")  # fmt: skip
    angle_fields: ClassVar[tuple[str, ...]] = ("amplitude_rad", "offset_rad")

    def program(self) -> npt.NDArray[np.float64]:
        prog = new_program(ProgKind.SINE, self.duration_s)
        prog[Prog.AMP], prog[Prog.OMEGA], prog[Prog.OFFSET] = self.amplitude_rad, self.omega_rad_s, self.offset_rad
        return prog

    def sine_omega_rad_s(self) -> float | None:
        return self.omega_rad_s


class LoadPlan(StepPlan):
    """Experiment (c): the step experiment with 0.8 kg attached (J 0.0085 → 0.036 kg·m²).

    The load is on from the start, or attached at attach_at_s during the run.
    """

    kind: Literal["load"] = "load"  # type: ignore[assignment]
    mass_kg: Real = Field(PAPER.load_mass_kg.value, ge=0.0, le=MAX_LOAD_KG, allow_inf_nan=False)
    attach_at_s: Real = Field(0.0, ge=0.0, le=MAX_DURATION_S, allow_inf_nan=False)

    def program(self) -> npt.NDArray[np.float64]:
        prog = super().program()
        prog[Prog.LOAD_KG], prog[Prog.LOAD_AT] = self.mass_kg, self.attach_at_s
        return prog


class TorqueStepPlan(_StepsPlan):
    """The inner loop alone, joint clamped, torque reference steps (Fig. 17); measures T_T."""

    kind: Literal["torque-step"] = "torque-step"
    duration_s: Duration = 3.0
    steps: StepList = Field(default=[(0.2, 1.0), (1.2, 2.0), (2.2, -1.0)], description="(time_s, torque_nm) pairs.",
                            json_schema_extra={"x-unit": "t (s) : torque (N·m)"})  # fmt: skip
    clamp_angle_rad: Real = Field(0.0, ge=-ANGLE_BOUND_RAD, le=ANGLE_BOUND_RAD, allow_inf_nan=False)
    angle_fields: ClassVar[tuple[str, ...]] = ("clamp_angle_rad",)
    metric_unit: ClassVar[MetricUnit | None] = "nm"
    own_metrics: ClassVar[tuple[str, ...]] = TORQUE_STEP_KEYS

    def metrics(self, data: npt.NDArray[np.float64], dp_max_kgcm2: float = DP_LIMIT_KGCM2) -> dict[str, Any]:
        """The torque's tracking (its errors in N·m) and T_T, the time each step takes (Fig. 17)."""
        steps = self.step_times_s()
        return {
            **tracking_metrics(data, dp_max_kgcm2, steps, torque=True),
            **torque_step_metrics(data[:, K_T], data[:, K_TAU_MEAS], data[:, K_TAU_REF], data[:, K_TAU_EST], steps),
        }

    def program(self) -> npt.NDArray[np.float64]:
        prog = new_program(ProgKind.TORQUE_STEPS, self.duration_s)
        set_steps(prog, list(self.steps), 0.0)
        prog[Prog.CLAMP] = prog[Prog.HOLD] = self.clamp_angle_rad
        return prog


class OpenLoopPlan(_Plan):
    """An identification plan: it drives the valves itself (its program's Δp), no controller runs.

    The safety supervisor stays active throughout: a trip takes the valves back from the plan.
    """

    metric_unit: ClassVar[MetricUnit | None] = None
    own_metrics: ClassVar[tuple[str, ...]] = EXCITATION_KEYS

    def open_loop_dp(self, t_s: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """The plan's Δp command at each time, kg/cm²."""
        return self._table(t_s)[:, OUT_DP]

    def metrics(self, data: npt.NDArray[np.float64], dp_max_kgcm2: float = DP_LIMIT_KGCM2) -> dict[str, Any]:
        """What the run excited (no reference to track)."""
        return excitation_metrics(data[:, K_ANGLE], data[:, K_DP], dp_max_kgcm2)


class OpenLoopStepPlan(OpenLoopPlan):
    """Identification: a Δp step on the valves, no controller; measures T_L, T_A and K."""

    kind: Literal["open-loop-step"] = "open-loop-step"
    duration_s: Duration = 1.5
    dp_kgcm2: Real = Field(1.0, ge=-DP_LIMIT_KGCM2, le=DP_LIMIT_KGCM2, allow_inf_nan=False,
                           description="Δp step, kg/cm².")  # fmt: skip
    step_at_s: Real = Field(0.1, ge=0.0, le=MAX_DURATION_S, allow_inf_nan=False)
    metric_unit: ClassVar[MetricUnit | None] = "rad"
    own_metrics: ClassVar[tuple[str, ...]] = OPEN_LOOP_STEP_KEYS

    @model_validator(mode="after")
    def _step_within_the_run(self) -> OpenLoopStepPlan:
        if self.step_at_s + MIN_DURATION_S > self.duration_s:
            raise ValueError(f"step_at_s: the step must come at least {MIN_DURATION_S} s before the end "
                             f"(duration_s {self.duration_s}, got {self.step_at_s})")  # fmt: skip
        return self

    def program(self) -> npt.NDArray[np.float64]:
        prog = new_program(ProgKind.DP_STEPS, self.duration_s)
        set_steps(prog, [(self.step_at_s, self.dp_kgcm2)], 0.0)
        return prog

    def step_times_s(self) -> tuple[float, ...]:
        return (self.step_at_s,)

    def metrics(self, data: npt.NDArray[np.float64], dp_max_kgcm2: float = DP_LIMIT_KGCM2) -> dict[str, Any]:
        """The angle's step against its own final value, and T_L, T_A, K of the step response."""
        final = np.full(data.shape[0], data[-1, K_ANGLE])
        return {
            **tracking_metrics(data, dp_max_kgcm2, self.step_times_s(), reference=final),
            **open_loop_step_metrics(data[:, K_T], data[:, K_ANGLE], self.step_at_s, self.dp_kgcm2),
        }


class _ScheduledPlan(OpenLoopPlan):
    """An open-loop plan of held Δp levels whose run length follows its schedule unless given."""

    lead_s: Real = Field(0.2, ge=0.0, le=10.0, allow_inf_nan=False, description="Δp 0 before the first level, s.")
    hold_s: Real = Field(0.6, ge=0.05, le=60.0, allow_inf_nan=False, description="Time each level is held, s.")

    @model_validator(mode="before")
    @classmethod
    def _duration_from_schedule(cls, data: Any) -> Any:
        if isinstance(data, dict) and "duration_s" not in data:
            try:
                probe = cls.model_construct(**{k: v for k, v in data.items() if k in cls.model_fields})
                end = float(probe.lead_s) + len(probe.schedule()) * float(probe.hold_s)
            except (TypeError, ValueError, ArithmeticError):
                return data  # the field validators say what is wrong
            return {**data, "duration_s": round(min(max(end + 0.1, MIN_DURATION_S), MAX_DURATION_S), 6)}
        return data

    @model_validator(mode="after")
    def _schedule_fits(self) -> _ScheduledPlan:
        levels = self.schedule()
        if len(levels) > MAX_STEPS:
            raise ValueError(f"the schedule has {len(levels)} levels; at most {MAX_STEPS}")
        end = self.lead_s + len(levels) * self.hold_s
        if end > self.duration_s + 1e-9:
            raise ValueError(f"duration_s: the schedule needs {end:g} s (lead_s + levels × hold_s); "
                             f"got {self.duration_s:g}")  # fmt: skip
        return self

    def schedule(self) -> list[float]:
        """The Δp levels in order, kg/cm², each held hold_s."""
        raise NotImplementedError

    def step_list(self) -> list[tuple[float, float]]:
        """(time_s, Δp) steps of the schedule."""
        return [(self.lead_s + k * self.hold_s, dp) for k, dp in enumerate(self.schedule())]

    def program(self) -> npt.NDArray[np.float64]:
        prog = new_program(ProgKind.DP_STEPS, self.duration_s)
        set_steps(prog, self.step_list(), 0.0)
        return prog

    def step_times_s(self) -> tuple[float, ...]:
        return tuple(t for t, _ in self.step_list())


DpLevel = Annotated[Real, Field(ge=-DP_LIMIT_KGCM2, le=DP_LIMIT_KGCM2, allow_inf_nan=False)]


class PcuStepsPlan(_ScheduledPlan):
    """Identification of the pressure control unit (eq. 4): Δp steps of both signs and several
    sizes, each followed by a return to 0; fits T_C, K_C and the dead time (`softarm identify`)."""

    kind: Literal["pcu-steps"] = "pcu-steps"
    duration_s: Duration = 7.5
    levels_kgcm2: list[DpLevel] = Field(default=[0.5, -0.5, 1.0, -1.0, 1.5, -1.5], min_length=1,
                                        max_length=MAX_STEPS // 2, description="Δp step sizes, kg/cm².")  # fmt: skip

    @field_validator("levels_kgcm2")
    @classmethod
    def _nonzero(cls, levels: list[float]) -> list[float]:
        if any(v == 0.0 for v in levels):
            raise ValueError("each level must be a step: nonzero, within ±2 kg/cm²")
        return levels

    def schedule(self) -> list[float]:
        return [v for level in self.levels_kgcm2 for v in (level, 0.0)]


class StaticLadderPlan(_ScheduledPlan):
    """The static characteristic: Δp held on a ladder of levels up to +dp_peak, down to −dp_peak and
    back to 0, the settled angle at each → the static map, its hysteresis loop and K_J."""

    kind: Literal["static-ladder"] = "static-ladder"
    duration_s: Duration = 32.3
    dp_peak_kgcm2: Real = Field(1.6, gt=0.0, le=DP_LIMIT_KGCM2, allow_inf_nan=False,
                                description="The ladder's top and bottom level, kg/cm².")  # fmt: skip
    levels_per_side: Count = Field(4, ge=1, le=MAX_STEPS // 4, description="Levels between 0 and dp_peak.")
    hold_s: Real = Field(2.0, ge=0.2, le=60.0, allow_inf_nan=False, description="Time each level is held, s.")

    def schedule(self) -> list[float]:
        n = self.levels_per_side
        d = self.dp_peak_kgcm2 / n
        ks = [*range(1, n + 1), *range(n - 1, -n - 1, -1), *range(-n + 1, 1)]
        return [k * d for k in ks]


class MultisinePlan(OpenLoopPlan):
    """Identification of the actuator and joint (eq. 3, 5), joint free: a multisine Δp of n_freqs
    log-spaced frequencies with Schroeder phases (a low crest factor), scaled to a peak of
    amplitude_kgcm2 and faded in and out; fits A, B, C, D (and J with force sensors)."""

    kind: Literal["multisine"] = "multisine"
    duration_s: Duration = 30.0
    amplitude_kgcm2: Real = Field(1.0, gt=0.0, le=DP_LIMIT_KGCM2, allow_inf_nan=False, description="Peak |Δp|, kg/cm².")
    offset_kgcm2: Real = Field(0.0, ge=-1.0, le=1.0, allow_inf_nan=False, description="Mean Δp, kg/cm².")
    f_min_hz: Real = Field(0.2, gt=0.0, le=50.0, allow_inf_nan=False, description="Lowest frequency, Hz.")
    f_max_hz: Real = Field(6.0, gt=0.0, le=50.0, allow_inf_nan=False, description="Highest frequency, Hz.")
    n_freqs: Count = Field(20, ge=1, le=MAX_STEPS, description="Number of frequencies.")
    ramp_s: Real = Field(0.5, ge=0.0, le=10.0, allow_inf_nan=False, description="Fade in and out, s.")
    load_kg: Real = Field(0.0, ge=0.0, le=MAX_LOAD_KG, allow_inf_nan=False,
                          description="Simulator: a mass attached from the start (a second run for J; "
                                      "on a rig, attach it by hand and give identify its inertia).")  # fmt: skip

    @model_validator(mode="after")
    def _in_range(self) -> MultisinePlan:
        if abs(self.offset_kgcm2) + self.amplitude_kgcm2 > DP_LIMIT_KGCM2:
            raise ValueError(f"amplitude_kgcm2: |offset_kgcm2| + amplitude_kgcm2 must stay within ±{DP_LIMIT_KGCM2:g} "
                             f"kg/cm² (got {abs(self.offset_kgcm2) + self.amplitude_kgcm2:g})")  # fmt: skip
        if not self.f_min_hz < self.f_max_hz and self.n_freqs > 1:
            raise ValueError(f"f_max_hz: must exceed f_min_hz (got {self.f_min_hz:g}, {self.f_max_hz:g})")
        if 2.0 * self.ramp_s >= self.duration_s:
            raise ValueError(f"ramp_s: the fades must leave part of the run (duration_s {self.duration_s:g})")
        return self

    def components(self) -> tuple[list[float], list[float]]:
        """(ω rad/s, Schroeder phase rad) per component."""
        n = self.n_freqs
        f = np.geomspace(self.f_min_hz, self.f_max_hz, n) if n > 1 else np.array([self.f_min_hz])
        k = np.arange(1, n + 1)
        return list(2.0 * np.pi * f), list(-np.pi * k * (k - 1) / n)

    def program(self) -> npt.NDArray[np.float64]:
        prog = new_program(ProgKind.DP_MULTISINE, self.duration_s)
        omegas, phases = self.components()
        set_multisine(prog, omegas, phases)
        prog[Prog.RAMP] = self.ramp_s
        prog[Prog.LOAD_KG], prog[Prog.LOAD_AT] = self.load_kg, 0.0
        prog[Prog.AMP] = 1.0
        crest = unit_crest(prog.tobytes(), math.ceil(self.duration_s / (1.0 / TICK_HZ)))  # np.arange's count
        prog[Prog.AMP] = self.amplitude_kgcm2 / max(crest, 1e-9)  # the peak |Δp − offset| is amplitude_kgcm2
        prog[Prog.INITIAL] = self.offset_kgcm2
        return prog


CREST_CHUNK_TICKS = 1 << 16
"""Ticks of the reference drawn at once to find a multisine's crest: an hour is 7.2 M ticks, whose
whole table would be 290 MB."""


@lru_cache(maxsize=64)
def unit_crest(prog_bytes: bytes, n_ticks: int) -> float:
    """The peak |Δp| of a multisine program at amplitude 1 over its run's ticks (1 for none).

    Drawn in chunks of the same ticks (t = k / 2000 s), so the figure is the one a whole table
    gives; cached by program, because a plan is validated again wherever it is read (GET
    /api/experiments/current rebuilds the running plan at each poll: 3 s for an hour's multisine).
    """
    if n_ticks <= 0:
        return 1.0
    prog = np.frombuffer(prog_bytes, dtype=np.float64).copy()
    out = np.empty((min(CREST_CHUNK_TICKS, n_ticks), N_PROGRAM_OUT))
    crest = 0.0
    for k0 in range(0, n_ticks, CREST_CHUNK_TICKS):
        k1 = min(k0 + CREST_CHUNK_TICKS, n_ticks)
        chunk = out[: k1 - k0]
        reference_table(prog, np.arange(k0, k1, dtype=np.float64) * (1.0 / TICK_HZ), chunk)
        crest = max(crest, float(np.max(np.abs(chunk[:, OUT_DP]))))
    return crest


class CriticalGainPlan(_Plan):
    """The Ziegler–Nichols experiment: P-only loop, gain raised until the oscillation holds.

    Its run is the trial at K_crit: its tracking metrics are that run's, its own the search's
    (app.experiments.critical fills them)."""

    own_metrics: ClassVar[tuple[str, ...]] = CRITICAL_GAIN_KEYS

    kind: Literal["critical-gain"] = "critical-gain"
    duration_s: Duration = 4.0
    step_rad: Real = Field(
        0.05, gt=0.0, le=0.5, allow_inf_nan=False, description="Small step that starts the oscillation."
    )
    kp_low: Real = Field(0.05, gt=0.0, le=P_MAX, allow_inf_nan=False,
                         description="Lower bracket of the search, (kg/cm²)/rad.")  # fmt: skip
    kp_high: Real = Field(50.0, gt=0.0, le=P_MAX, allow_inf_nan=False, description="Upper bracket of the search.")
    iterations: Count = Field(24, ge=4, le=60)
    angle_fields: ClassVar[tuple[str, ...]] = ("step_rad",)

    @model_validator(mode="after")
    def _bracket_in_order(self) -> CriticalGainPlan:
        if not self.kp_low < self.kp_high:
            raise ValueError(f"kp_high: must exceed kp_low (got kp_low {self.kp_low}, kp_high {self.kp_high})")
        return self

    def program(self) -> npt.NDArray[np.float64]:
        prog = new_program(ProgKind.ANGLE_STEPS, self.duration_s)
        set_steps(prog, [(0.1, self.step_rad)], 0.0)
        return prog


class RelayPlan(_Plan):
    """Relay auto-tuning (Åström–Hägglund): a bounded relay on Δp holds the joint in a small
    limit cycle about angle_rad, which gives K_crit and T_crit without approaching instability.

    Any controller may be named: the plan runs the relay law, and its metrics propose that
    controller's Ziegler–Nichols gains.
    """

    kind: Literal["relay"] = "relay"
    duration_s: Duration = 6.0
    angle_rad: Real = Field(0.0, ge=-1.0, le=1.0, allow_inf_nan=False, description="Angle the cycle is about, rad.")
    relay_dp_kgcm2: Real = Field(0.5, gt=0.0, le=1.0, allow_inf_nan=False,
                                 description="Relay amplitude d around the static Δp, kg/cm².")  # fmt: skip
    hysteresis_rad: Real = Field(0.002, ge=0.0, le=0.05, allow_inf_nan=False,
                                 description="Relay hysteresis ε on the error, rad.")  # fmt: skip
    settle_s: Real = Field(2.0, ge=0.0, le=MAX_DURATION_S, allow_inf_nan=False,
                           description="Start-up left out of the estimate, s.")  # fmt: skip
    angle_fields: ClassVar[tuple[str, ...]] = ("angle_rad",)
    metric_unit: ClassVar[MetricUnit | None] = None  # its reference is the set-point it cycles about
    own_metrics: ClassVar[tuple[str, ...]] = RELAY_KEYS

    @model_validator(mode="after")
    def _settle_before_the_end(self) -> RelayPlan:  # after: the defaults are checked too
        if self.settle_s >= self.duration_s - 0.5:
            raise ValueError(f"settle_s: must leave at least 0.5 s of the run for the estimate "
                             f"(duration_s {self.duration_s}, got {self.settle_s})")  # fmt: skip
        return self

    def program(self) -> npt.NDArray[np.float64]:
        prog = new_program(ProgKind.RELAY, self.duration_s)
        set_steps(prog, [], self.angle_rad)
        prog[Prog.RELAY_DP], prog[Prog.RELAY_H] = self.relay_dp_kgcm2, self.hysteresis_rad
        return prog

    def metrics(self, data: npt.NDArray[np.float64], dp_max_kgcm2: float = DP_LIMIT_KGCM2) -> dict[str, Any]:
        """K_crit, T_crit, the cycle's amplitude and the ZN gains they give (every key, null
        where no cycle was found)."""
        est = relay_estimate(data[:, K_T], data[:, K_REF], data[:, K_ANGLE], data[:, K_DP], self.settle_s,
                             self.hysteresis_rad)  # fmt: skip
        if est is None:
            return {**dict.fromkeys(RELAY_KEYS), "relay_cycles": 0}
        return {"K_crit": est.K_crit, "T_crit_s": est.T_crit_s, "relay_amplitude_rad": est.amplitude_rad,
                "relay_dp_kgcm2": est.relay_dp_kgcm2, "relay_cycles": est.cycles, "zn_pid": est.zn_pid,
                "zn_pi": est.zn_pi}  # fmt: skip


JointName = Annotated[str, Field(pattern=r"^[a-z][a-z0-9_-]{0,31}$")]
"""A rig joint's name (app.rigs.model's rule)."""


class PathPoint(BaseModel):
    """A waypoint of a joint-space path: when, and each driven joint's angle there."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    t_s: Real = Field(gt=0.0, le=MAX_DURATION_S, allow_inf_nan=False, description="Plan time of the waypoint, s.")
    angles_rad: list[Annotated[Real, Field(ge=-ANGLE_BOUND_RAD, le=ANGLE_BOUND_RAD, allow_inf_nan=False)]] = Field(
        min_length=1, max_length=12, description="Each driven joint's angle at the waypoint, in `joints`' order, rad."
    )


class PathPlan(_Plan):
    """A joint-space path: several joints at once through waypoints, each segment a minimum-jerk
    profile (at rest at every waypoint; the velocity, acceleration and jerk go to the feedforward).
    `joints` names the rig's joints it drives (none: the plan's own joint), each waypoint one angle
    per joint; the others hold. The first segment leaves each joint from where it is held."""

    kind: Literal["path"] = "path"
    duration_s: Duration = 5.0
    joints: list[JointName] = Field(
        default_factory=list, max_length=12, description="The rig's joints the path drives, in order ([]: the plan's)."
    )
    waypoints: list[PathPoint] = Field(
        default_factory=lambda: [PathPoint(t_s=t, angles_rad=[q]) for t, q in ((1.0, 0.4), (2.5, -0.3), (4.0, 0.0))],
        min_length=1,
        description="The waypoints, times increasing, the last within duration_s.",
    )
    angle_fields: ClassVar[tuple[str, ...]] = ("waypoints",)

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        width = max(1, len(self.joints))
        if len(set(self.joints)) != len(self.joints):
            raise ValueError(f"joints: each joint once (got {', '.join(self.joints)})")
        times = [p.t_s for p in self.waypoints]
        for k, p in enumerate(self.waypoints):
            if len(p.angles_rad) != width:
                raise ValueError(f"waypoints.{k}.angles_rad: one angle per joint the path drives ({width}; "
                                 f"got {len(p.angles_rad)})")  # fmt: skip
            if k and times[k] <= times[k - 1]:
                raise ValueError(f"waypoints.{k}.t_s: times must increase ({times[k]:g} after {times[k - 1]:g})")
            if times[k] - (times[k - 1] if k else 0.0) < MIN_SEGMENT_S:
                raise ValueError(f"waypoints.{k}.t_s: a segment lasts {MIN_SEGMENT_S:g} s at least (one outer "
                                 f"tick; got {times[k] - (times[k - 1] if k else 0.0):g} s)")  # fmt: skip
        if times[-1] > self.duration_s:
            raise ValueError(f"waypoints: the last at {times[-1]:g} s is after duration_s ({self.duration_s:g} s)")
        if path_size(len(times), width) > MAX_PATH_WORDS:
            raise ValueError(f"waypoints: at most {MAX_PATH_WORDS} words of path ({len(times)} waypoints of "
                             f"{width} joints take {path_size(len(times), width)})")  # fmt: skip
        return self

    def _shaped(self) -> bool:
        """One angle per driven joint at every waypoint, within the program's room (else _consistent says which)."""
        width = max(1, len(self.joints))
        return all(len(p.angles_rad) == width for p in self.waypoints) and (
            path_size(len(self.waypoints), width) <= MAX_PATH_WORDS
        )

    def limits_error(self, limit_rad: float, why: str) -> tuple[str, str] | None:
        return super().limits_error(limit_rad, why) if self._shaped() else None

    def program(self, joints: list[int] | None = None) -> npt.NDArray[np.float64]:
        """The path's program; `joints`: the rig joint each column drives (its index; by default the
        plan's own joint, 0, for one column, and 0, 1, … for several until a rig places them)."""
        width = max(1, len(self.joints))
        indices = joints if joints is not None else list(range(width))
        prog = new_program(ProgKind.ANGLE_PATH, self.duration_s)
        times = [p.t_s for p in self.waypoints]
        set_path(prog, times, [(indices[c], [p.angles_rad[c] for p in self.waypoints]) for c in range(width)])
        return prog

    def driven(self, target: str) -> list[str]:
        """The rig joints this path drives, in column order (its own joint `target` when it names none)."""
        return list(self.joints) or [target]


Plan = Annotated[
    StepPlan
    | SinePlan
    | LoadPlan
    | TorqueStepPlan
    | OpenLoopStepPlan
    | CriticalGainPlan
    | RelayPlan
    | PcuStepsPlan
    | MultisinePlan
    | StaticLadderPlan
    | PathPlan,
    Field(discriminator="kind"),
]
PLAN_ADAPTER: TypeAdapter[Plan] = TypeAdapter(Plan)
PLAN_CLASSES: dict[str, type[Plan]] = {cls.model_fields["kind"].default: cls for cls in get_args(get_args(Plan)[0])}
"""Plan kind → plan class, built from the `Plan` union: the one table keyed by kind."""
check_names(PLAN_CLASSES, PLAN_KINDS, "plans")


def warm_up() -> None:
    """Validate every plan kind's defaults once, so that the compiled reference programs (numba and
    its cache: 0.5–3 s) load in whoever calls this at start-up, not in the first request that
    checks a plan (on a server's event loop, where a calibration's start once waited 5 s for it)."""
    for cls in PLAN_CLASSES.values():
        cls()


def tracking_metrics(
    data: npt.NDArray[np.float64],
    dp_max_kgcm2: float = DP_LIMIT_KGCM2,
    step_times_s: tuple[float, ...] = (),
    sine_omega_rad_s: float | None = None,
    torque: bool = False,
    reference: npt.NDArray[np.float64] | None = None,
) -> dict[str, Any]:
    """How a run's response tracked its reference (the angle, or the torque): the common metrics."""
    response = data[:, K_TAU_MEAS] if torque else data[:, K_ANGLE]
    if reference is None:
        reference = data[:, K_TAU_REF] if torque else data[:, K_REF]
    return compute_metrics(data[:, K_T], reference, response, data[:, K_DP], dp_max_kgcm2=dp_max_kgcm2,
                           step_times_s=step_times_s, sine_omega_rad_s=sine_omega_rad_s,
                           unit="nm" if torque else "rad")  # fmt: skip


def metrics_of(
    plan: Plan | None, data: npt.NDArray[np.float64], dp_max_kgcm2: float = DP_LIMIT_KGCM2
) -> dict[str, Any]:
    """A run's metrics: its plan's, or the tracking ones of a free recording (no plan)."""
    return plan.metrics(data, dp_max_kgcm2) if plan is not None else tracking_metrics(data, dp_max_kgcm2)


def rig_metrics(
    own: dict[str, Any], target: str, joints: Mapping[str, tuple[npt.NDArray[np.float64], float] | None]
) -> dict[str, Any]:
    """A rig run's metrics: the plan's joint's (`own`) at the top, and every joint's under `joints` in
    the rig's order (the plan's joint's again; a held joint's, which ran no plan, how it tracked its
    reference from its samples and Δp limit). The one rule of the headless runner and the recorder."""
    each = {name: dict(own) if name == target or run is None else metrics_of(None, run[0], run[1])
            for name, run in joints.items()}  # fmt: skip
    return {**own, JOINTS_KEY: each}


def run_metric_keys(plan_kind: str | None) -> tuple[str, ...]:
    """Every key a run of `plan_kind` has in its metrics (None: a free recording), in order."""
    return PLAN_CLASSES[plan_kind].metric_keys() if plan_kind is not None else metric_keys("rad")


def scalar_metric_keys(plan_kind: str | None) -> tuple[str, ...]:
    """The metrics of a run of `plan_kind` that are one number each."""
    return tuple(k for k in run_metric_keys(plan_kind) if k not in NON_SCALAR_KEYS)


def all_metric_keys() -> tuple[str, ...]:
    """Every metric any run may have (the wire type's fields), each once; a rig's run adds its joints'."""
    return (*dict.fromkeys(k for kind in (None, *PLAN_CLASSES) for k in run_metric_keys(kind)), JOINTS_KEY)


NO_CONTROLLER = "off"


IDENTIFICATION_KINDS: tuple[str, ...] = ("open-loop-step", "pcu-steps", "multisine", "static-ladder")
"""The open-loop plans `softarm identify` fits the model from."""


def runs_controller(plan: Plan) -> bool:
    """False for a plan that drives the valves itself (the identification plans): no controller runs."""
    return not isinstance(plan, OpenLoopPlan)


def controller_of(plan: Plan, controller: str) -> str:
    """The controller a run of `plan` is catalogued under: the one named, or "off" for a plan that
    runs none (open-loop-step), whatever controller was named with it."""
    return controller if runs_controller(plan) else NO_CONTROLLER


def check_plan_controller(plan: Plan, controller: str, live: bool = False, field: str = "controller") -> None:
    """Whether `controller` may run `plan`; ValueError naming `field` (or plan.kind) and what is allowed.

    The one rule of the CLI, REST and ControlClient, and through plan_law the loop's: a plan that
    runs a controller needs one (not off), a torque plan one with a torque loop; a plan that drives
    the valves itself (open-loop-step) runs none, so any controller goes with it. Live (`live`),
    critical-gain is refused: it is a search over many runs, run headless.
    """
    if controller not in PRESETS:
        raise ValueError(f"{field}: unknown {controller!r}; allowed: {', '.join(PRESETS)}")
    if live and isinstance(plan, CriticalGainPlan):
        raise ValueError("plan.kind: critical-gain runs headless only (softarm experiment): a search over many runs")
    if not runs_controller(plan):
        return
    law = PRESETS[controller].law
    if law == Law.OFF:
        raise ValueError(f"{field}: a plan needs a controller, not off")
    try:
        plan_law(plan.program(), law)
    except ValueError as exc:  # the loop's own rule, named as the caller names the controller
        raise ValueError(f"{field}: {controller}: {str(exc).removeprefix('controller: ')}") from None


def plan_loop(plan: Plan, law: Law, gains: dict[str, Any]) -> tuple[Law, dict[str, Any]]:
    """The law and gains the loop runs for `plan` under a controller of `law` with `gains` (every
    key of its model): what the stability gate judges.

    plan_law's rule: a torque plan runs the inner loop alone (on the force sensors for PI-PI),
    the relay and an open-loop step run no gains (empty), any other plan the controller as named.
    """
    run_law, sensors = plan_law(plan.program(), law)
    if run_law == law:
        return law, dict(gains)
    if run_law != Law.TORQUE:
        return run_law, {}
    model = LAWS[Law.TORQUE].gains
    inner = {k: v for k, v in gains.items() if k in model.model_fields}
    return run_law, model.model_validate({**inner, "feedback": "sensors" if sensors else "model"}).model_dump()


def parse_plan(data: dict[str, Any]) -> Plan:
    """Validate a plan; raises ValueError naming the field and what is allowed."""
    kind = data.get("kind")
    if kind not in PLAN_KINDS:
        raise ValueError(f"plan: unknown kind {kind!r}; allowed: {', '.join(PLAN_KINDS)}")
    try:
        return PLAN_ADAPTER.validate_python(data)
    except ValidationError as exc:
        raise ValueError(validation_message(exc, tags=PLAN_KINDS)) from None
