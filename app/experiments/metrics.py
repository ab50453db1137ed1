"""Performance metrics of one run: error integrals, step metrics per segment, sine phase lag.

One implementation serves the headless runner, the live system and the report, so a number means
the same thing everywhere. The result is a flat, JSON-serializable dict whose keys are always
present (None where a metric does not apply or cannot be computed).

Definitions (e = reference − response, t from the run's start):

- ``iae`` = ∫|e| dt, ``ise`` = ∫e² dt, ``itae`` = ∫t·|e| dt (trapezoidal rule on the uniform grid),
  ``max_abs_error_<unit>``, ``rms_error_<unit>`` over the whole run;
  ``saturation_fraction`` = fraction of samples with |Δp_cmd| ≥ dp_max − 1e-9;
  ``dp_chatter_kgcm2`` = standard deviation of the per-tick Δp command increments (what the
  valves see of encoder quantisation and sensor noise passed through the gains).
- Steps: the run is cut at ``step_times_s``; a segment runs from its step time to the next one (or
  the end). Its start value y0 is the response at the first sample at or after the step time, its
  target is the reference at the segment's last sample (robust to whether the step sample itself
  already carries the new reference). Rise time (10–90 % of the change), overshoot (% of the
  change beyond the target), settling time (from the step time until the response stays within
  ``settle_band`` × |change| of the target) come from ``control.step_info`` on the normalised
  segment (y − y0)·sign(change); steady-state error is target − mean(response over the segment's
  last 10 %). A segment gets no step metrics (None) when its change is below 1e-9 or when the
  reference does not change at its step time (e.g. a load event listed as a step time). A
  segment's ``iae`` includes the interval up to the next segment's first sample, so the
  segments' IAEs add up to the run's IAE from the first step on. Run-level step metrics are the
  worst segment (max; for the steady-state error the largest magnitude, sign kept); a segment
  that never reaches 90 % or never settles has None there, and then the run-level value is None
  too (never is worse than any number).
- Sine: a·sin(ωt) + b·cos(ωt) + c is fitted by least squares to reference and response after the
  first full period; ``phase_lag_deg`` = phase(reference) − phase(response) wrapped to (−180, 180]
  (positive when the response lags), ``delay_s`` = lag / ω, ``amplitude_ratio`` = response / ref.

The plans' own metrics are here too (the service adds them to a run's): a torque step's time
constant T_T and 90 % times per step (``reach_times_s``: from the response just before the step to
the reference at the segment's end, the first sample that covers the fraction), and the model
torque's RMS error; the open-loop step's T_L, T_A (inflection tangent, section 3.3) and static
gain, its final value the mean over the last 20 % after the step. Window figures the report
quotes (``peak_to_peak``, ``mean_per_period``) take their window explicitly.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.analysis.linear import inflection_tangent
from drivers.params import DP_LIMIT_KGCM2

logger = logging.getLogger(__name__)

SATURATION_TOL_KGCM2 = 1e-9
"""A command within this of dp_max counts as saturated."""

MIN_STEP_CHANGE = 1e-9
"""Segments whose change (target − y0) is smaller than this get no step metrics."""

RISE_TIME_LIMITS = (0.1, 0.9)
"""Rise time is measured between these fractions of the change."""

STEADY_STATE_FRACTION = 0.1
"""Steady-state error is averaged over this last fraction of a segment."""

TIME_CONSTANT_FRACTION = 1.0 - math.exp(-1.0)
"""A first-order lag covers this fraction (63.2 %) of a step in one time constant."""

REACHED_FRACTION = 0.9
"""A torque step counts as reached at this fraction of its change (the paper's 'reached after')."""

FINAL_VALUE_FRACTION = 0.2
"""An open-loop step's final value is the mean over this last fraction of the time after the step."""


def metric_keys(unit: str = "rad") -> tuple[str, ...]:
    """All top-level keys ``compute_metrics`` returns for ``unit``, in order.

    Useful for tables and catalog columns that must not drift from the metrics.
    """
    return (
        "iae",
        "ise",
        "itae",
        f"max_abs_error_{unit}",
        f"rms_error_{unit}",
        "saturation_fraction",
        "dp_chatter_kgcm2",
        "rise_time_s",
        "overshoot_pct",
        "settling_time_s",
        f"steady_state_error_{unit}",
        "segments",
        "phase_lag_deg",
        "delay_s",
        "amplitude_ratio",
    )


# -- which metrics a run has: one table -------------------------------------------------------
# A run's metrics are the common ones (metric_keys, errors in rad, or N·m for a torque run) and
# its plan's own: each plan class names its unit and its own keys (app.experiments.plans), and
# the sweep's columns, the CLI's --sort/--metric and the wire type (backend.schemas.RunMetrics)
# follow from them.

TORQUE_STEP_KEYS = ("T_T_s", "T_T_per_step_s", "t90_per_step_s", "torque_model_error_rms_nm")
"""torque_step_metrics' keys."""
OPEN_LOOP_STEP_KEYS = ("T_L_s", "T_A_s", "TL_over_TA", "K_rad_per_kgcm2")
"""open_loop_step_metrics' keys."""
RELAY_KEYS = ("K_crit", "T_crit_s", "relay_amplitude_rad", "relay_dp_kgcm2", "relay_cycles", "zn_pid", "zn_pi")
"""A relay run's keys (it has no tracking error: its reference is the set-point it cycles about)."""
CRITICAL_GAIN_KEYS = ("K_crit", "T_crit_s", "zn_gains", "trials")
"""What the critical-gain search adds to its run at K_crit."""
EXCITATION_KEYS = ("angle_peak_rad", "angle_std_rad", "dp_peak_kgcm2", "dp_std_kgcm2", "saturation_fraction")
"""excitation_metrics' keys: what an identification run excited (it tracks no reference)."""

JOINTS_KEY = "joints"
"""A rig's run: every joint's metrics by the joint's name (the plan's joint's are also the run's own)."""

NON_SCALAR_KEYS = frozenset({"segments", "T_T_per_step_s", "t90_per_step_s", "zn_pid", "zn_pi", "zn_gains", JOINTS_KEY})
"""Metrics that are lists or tables, not one number (no column of a sweep's summary)."""


def _opt(x: Any) -> float | None:
    """A plain Python float, or None for NaN/inf (JSON has neither)."""
    v = float(x)
    return v if math.isfinite(v) else None


def _trapz_uniform(x: NDArray[np.float64], dt_s: float) -> float:
    """Trapezoidal integral of uniformly sampled x (cheaper than np.trapezoid with a t array)."""
    if x.size < 2:
        return 0.0
    return dt_s * (float(x.sum()) - 0.5 * (float(x[0]) + float(x[-1])))


def _settling_time_direct(yn: NDArray[np.float64], T_s: NDArray[np.float64], band: float) -> float | None:
    """Settling time of a normalised segment (target 1), same rule as ``control.step_info``.

    Used only where step_info cannot run (the response never reaches the 90 % level, where
    step_info raises IndexError).
    """
    outside = np.flatnonzero(np.abs(yn - 1.0) >= band)
    settled = 0 if outside.size == 0 else int(outside[-1]) + 1
    return float(T_s[settled]) if settled < T_s.size else None


def _step_segment(
    T_s: NDArray[np.float64],
    y: NDArray[np.float64],
    y0: float,
    target: float,
    settle_band: float,
) -> tuple[float | None, float | None, float | None]:
    """Rise time, overshoot and settling time of one segment (T_s from the step time).

    Normalises the segment to a unit positive step from zero, so negative steps and a non-zero
    start work with ``control.step_info`` (which assumes a step from 0 and uses the sign of the
    final value only for the crossing tests).
    """
    change = target - y0
    yn = (y - y0) / change  # 0 at the start, 1 at the target, whatever the sign of the change
    if not np.all(np.isfinite(yn)):
        return None, None, None
    if float(yn.max()) < RISE_TIME_LIMITS[1]:
        # Never reaches 90 %: no rise time, no overshoot; step_info would raise here.
        return None, 0.0, _settling_time_direct(yn, T_s, settle_band)
    import control as ct  # loaded on first use (with matplotlib): not at every server's start

    info = ct.step_info(
        yn,
        T_s,
        yfinal=1.0,
        SettlingTimeThreshold=settle_band,
        RiseTimeLimits=RISE_TIME_LIMITS,
    )
    return _opt(info["RiseTime"]), _opt(info["Overshoot"]), _opt(info["SettlingTime"])


def _worst(values: list[float | None]) -> float | None:
    """Largest value; None if any is None (did not happen is worse than any number)."""
    if not values or any(v is None for v in values):
        return None
    return max(v for v in values if v is not None)


def _step_metrics(
    t_s: NDArray[np.float64],
    reference: NDArray[np.float64],
    response: NDArray[np.float64],
    abs_e: NDArray[np.float64],
    dt_s: float,
    step_times_s: Sequence[float],
    settle_band: float,
    unit: str,
) -> tuple[list[dict[str, Any]], dict[str, float | None]]:
    """Per-segment step metrics and the run-level worst case."""
    sse_key = f"steady_state_error_{unit}"
    mae_key = f"max_abs_error_{unit}"
    n = t_s.size
    # Tolerance so that a step time equal to a sample time (up to rounding) starts at that sample.
    tol_s = 1e-6 * dt_s
    times = sorted(float(ts) for ts in step_times_s if t_s[0] - tol_s <= ts <= t_s[-1] + tol_s)
    starts = np.searchsorted(t_s, np.asarray(times, dtype=np.float64) - tol_s, side="left")

    segments: list[dict[str, Any]] = []
    rise: list[float | None] = []
    over: list[float | None] = []
    settle: list[float | None] = []
    sse: list[float] = []
    for k, (ts, i0) in enumerate(zip(times, starts, strict=True)):
        i0 = int(i0)
        i1 = int(starts[k + 1]) if k + 1 < len(times) else n
        if i1 - i0 < 2:
            continue  # repeated step time or a step at the very last sample
        y = response[i0:i1]
        y0 = float(y[0])
        target = float(reference[i1 - 1])
        n_tail = max(1, round(STEADY_STATE_FRACTION * (i1 - i0)))
        seg: dict[str, Any] = {
            "t_start_s": float(ts),
            "target": _opt(target),
            "rise_time_s": None,
            "overshoot_pct": None,
            "settling_time_s": None,
            sse_key: None,
            # Up to and including the next segment's first sample, so segment IAEs add up to the run's.
            "iae": _opt(_trapz_uniform(abs_e[i0 : min(i1 + 1, n)], dt_s)),
            mae_key: _opt(abs_e[i0:i1].max()),
        }
        ref_before = float(reference[i0 - 1]) if i0 > 0 else y0
        if (
            math.isfinite(target - y0)
            and abs(target - y0) >= MIN_STEP_CHANGE
            and abs(target - ref_before) >= MIN_STEP_CHANGE
        ):
            r, o, s = _step_segment(t_s[i0:i1] - ts, y, y0, target, settle_band)
            e_ss = _opt(target - float(y[-n_tail:].mean()))
            seg.update({"rise_time_s": r, "overshoot_pct": o, "settling_time_s": s, sse_key: e_ss})
            rise.append(r)
            over.append(o)
            settle.append(s)
            if e_ss is not None:
                sse.append(e_ss)
        segments.append(seg)

    worst: dict[str, float | None] = {
        "rise_time_s": _worst(rise),
        "overshoot_pct": _worst(over),
        "settling_time_s": _worst(settle),
        sse_key: max(sse, key=abs) if sse else None,  # largest magnitude, sign kept
    }
    return segments, worst


def _sine_metrics(
    tau_s: NDArray[np.float64],
    reference: NDArray[np.float64],
    response: NDArray[np.float64],
    omega_rad_s: float,
) -> dict[str, float | None]:
    """Phase lag, delay and amplitude ratio from a least-squares sinusoid fit after one period."""
    none: dict[str, float | None] = {"phase_lag_deg": None, "delay_s": None, "amplitude_ratio": None}
    period_s = 2.0 * math.pi / omega_rad_s
    i0 = int(np.searchsorted(tau_s, period_s, side="left"))
    if i0 >= tau_s.size or tau_s[-1] - tau_s[i0] < period_s or tau_s.size - i0 < 3:
        logger.debug("sine metrics skipped: less than one period after the first one")
        return none
    wt = omega_rad_s * tau_s[i0:]
    ref_w, resp_w = reference[i0:], response[i0:]
    if not (np.all(np.isfinite(ref_w)) and np.all(np.isfinite(resp_w))):
        return none
    sn, cs = np.sin(wt), np.cos(wt)
    # Normal equations of the fit [sin, cos, 1]·(a, b, c) ≈ y, well conditioned over ≥ 1 period.
    # Sums of elementwise products, not matmul/np.dot: multithreaded BLAS stalls for ms when the
    # cores are busy (the live system), numpy's own loops do not.
    s_sc = float((sn * cs).sum())
    gram = np.array(
        [
            [float((sn * sn).sum()), s_sc, float(sn.sum())],
            [s_sc, float((cs * cs).sum()), float(cs.sum())],
            [float(sn.sum()), float(cs.sum()), float(wt.size)],
        ]
    )
    rhs = np.array([[float((sn * y).sum()), float((cs * y).sum()), float(y.sum())] for y in (ref_w, resp_w)])
    coef = np.linalg.solve(gram, rhs.T)  # rows a, b, c; columns reference, response
    amp_ref = math.hypot(coef[0, 0], coef[1, 0])
    amp_resp = math.hypot(coef[0, 1], coef[1, 1])
    if amp_ref <= 0.0:
        return none
    ratio = amp_resp / amp_ref
    if amp_resp <= 1e-12 * amp_ref:
        return {**none, "amplitude_ratio": _opt(ratio)}
    # a·sin + b·cos = R·sin(ωt + φ) with φ = atan2(b, a).
    lag_deg = math.degrees(math.atan2(coef[1, 0], coef[0, 0]) - math.atan2(coef[1, 1], coef[0, 1]))
    lag_deg = 180.0 - (180.0 - lag_deg) % 360.0  # wrap to (−180, 180]
    return {
        "phase_lag_deg": _opt(lag_deg),
        "delay_s": _opt(math.radians(lag_deg) / omega_rad_s),
        "amplitude_ratio": _opt(ratio),
    }


def compute_metrics(
    t_s: ArrayLike,
    reference: ArrayLike,
    response: ArrayLike,
    dp_cmd_kgcm2: ArrayLike,
    *,
    dp_max_kgcm2: float = DP_LIMIT_KGCM2,
    step_times_s: Sequence[float] = (),
    sine_omega_rad_s: float | None = None,
    settle_band: float = 0.02,
    unit: str = "rad",
) -> dict[str, Any]:
    """All metrics of one run (see the module docstring for the definitions).

    Args:
        t_s: Sample times, equally spaced (the loop's own clock), at least two samples.
        reference: Reference in ``unit`` (rad for position runs, nm for torque runs).
        response: Measured response in ``unit``.
        dp_cmd_kgcm2: Commanded pressure difference, for the saturation fraction.
        dp_max_kgcm2: Command limit (the paper's ±2 kg/cm²).
        step_times_s: Times at which the reference steps (any order; times outside the run
            are ignored); empty for no step metrics.
        sine_omega_rad_s: Angular frequency of a sine reference; None for no sine metrics.
        settle_band: Settling band as a fraction of each step's change.
        unit: Unit suffix of the error keys, e.g. ``max_abs_error_rad``.

    Returns:
        A dict with the keys of ``metric_keys(unit)``: plain floats or None, ``segments`` a list
        of per-segment dicts (empty without step times).

    Raises:
        ValueError: On mismatched lengths, fewer than two samples or invalid options.
    """
    t = np.asarray(t_s, dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)
    y = np.asarray(response, dtype=np.float64)
    dp = np.asarray(dp_cmd_kgcm2, dtype=np.float64)
    n = t.size
    for name, arr in (("t_s", t), ("reference", ref), ("response", y), ("dp_cmd_kgcm2", dp)):
        if arr.ndim != 1 or arr.size != n:
            raise ValueError(f"{name} must be 1-D with {n} samples like t_s, got shape {arr.shape}")
    if n < 2:
        raise ValueError(f"need at least 2 samples, got {n}")
    if not unit.isidentifier():
        raise ValueError(f"unit must be an identifier suffix such as 'rad' or 'nm', got {unit!r}")
    if not 0.0 < settle_band < 1.0:
        raise ValueError(f"settle_band must be in (0, 1), got {settle_band}")
    if sine_omega_rad_s is not None and not sine_omega_rad_s > 0.0:
        raise ValueError(f"sine_omega_rad_s must be positive, got {sine_omega_rad_s}")
    dt_s = float(t[-1] - t[0]) / (n - 1)
    if not dt_s > 0.0:
        raise ValueError("t_s must increase")

    e = ref - y
    abs_e = np.abs(e)
    tau = t - t[0]
    out: dict[str, Any] = {
        "iae": _opt(_trapz_uniform(abs_e, dt_s)),
        "ise": _opt(_trapz_uniform(e * e, dt_s)),
        "itae": _opt(_trapz_uniform(tau * abs_e, dt_s)),
        f"max_abs_error_{unit}": _opt(abs_e.max()),
        f"rms_error_{unit}": _opt(math.sqrt(float((e * e).sum()) / n)),  # no BLAS dot, see _sine_metrics
        "saturation_fraction": float(np.count_nonzero(np.abs(dp) >= dp_max_kgcm2 - SATURATION_TOL_KGCM2)) / n,
        "dp_chatter_kgcm2": _opt(increment_std(dp)),
    }

    segments, worst = _step_metrics(t, ref, y, abs_e, dt_s, step_times_s, settle_band, unit)
    out.update(worst)
    out["segments"] = segments

    if sine_omega_rad_s is None:
        out.update({"phase_lag_deg": None, "delay_s": None, "amplitude_ratio": None})
    else:
        out.update(_sine_metrics(tau, ref, y, float(sine_omega_rad_s)))
    return {k: out[k] for k in metric_keys(unit)}


def increment_std(x: ArrayLike) -> float:
    """Standard deviation of the per-sample increments of x (0 for fewer than two increments)."""
    d = np.diff(np.asarray(x, dtype=np.float64))
    return float(np.std(d)) if d.size > 1 else 0.0


def reach_times_s(
    t_s: ArrayLike, response: ArrayLike, reference: ArrayLike, step_times_s: Sequence[float], fraction: float
) -> list[float | None]:
    """Per reference step, the time from the step until the response first covers `fraction` of it.

    A step's segment runs to the next step time (the last one to the end); its change goes from
    the response at the sample before the segment to the reference at the segment's last sample.
    None where a segment has under two samples, no change (< 1e-9) or never gets there. With
    TIME_CONSTANT_FRACTION this is a first-order lag's time constant (T_T, Fig. 17).
    """
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    t = np.asarray(t_s, dtype=np.float64)
    y = np.asarray(response, dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)
    out: list[float | None] = []
    bounds = [*step_times_s, float(t[-1]) + 1.0]
    for t0, t1 in itertools.pairwise(bounds):
        idx = np.flatnonzero((t >= t0) & (t < t1))
        if idx.size < 2:
            out.append(None)
            continue
        y0 = y[max(idx[0] - 1, 0)]
        change = ref[idx[-1]] - y0
        if abs(change) < MIN_STEP_CHANGE:
            out.append(None)
            continue
        hit = np.flatnonzero((y[idx] - y0) / change >= fraction)
        out.append(float(t[idx[hit[0]]] - t0) if hit.size else None)
    return out


def peak_to_peak(t_s: ArrayLike, x: ArrayLike, t0_s: float, t1_s: float) -> float:
    """Peak-to-peak of x over t0_s ≤ t < t1_s: how far a run is from rest in that window."""
    t = np.asarray(t_s, dtype=np.float64)
    window = (t >= t0_s) & (t < t1_s)
    if not window.any():
        raise ValueError(f"no samples in [{t0_s}, {t1_s})")
    return float(np.ptp(np.asarray(x, dtype=np.float64)[window]))


def mean_per_period(t_s: ArrayLike, x: ArrayLike, period_s: float) -> list[float]:
    """Mean of x over each full period [k T, (k + 1) T) from t = 0 that the samples cover.

    On a sine run the mean tracking error per reference period shows a slowly decaying bias.
    """
    if not period_s > 0.0:
        raise ValueError(f"period_s must be positive, got {period_s}")
    t = np.asarray(t_s, dtype=np.float64)
    xs = np.asarray(x, dtype=np.float64)
    dt_s = float(t[-1] - t[0]) / max(t.size - 1, 1)
    n = int((float(t[-1]) + dt_s) // period_s)
    return [float(xs[(t >= k * period_s) & (t < (k + 1) * period_s)].mean()) for k in range(n)]


def step_response_after(
    t_s: ArrayLike, response: ArrayLike, step_at_s: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """An open-loop step as section 3.3 reads it: time since the step, change since the sample
    before it, and the final change (mean over the last FINAL_VALUE_FRACTION of that time)."""
    t = np.asarray(t_s, dtype=np.float64)
    y = np.asarray(response, dtype=np.float64)
    after = t >= step_at_s
    if not after.any():
        raise ValueError(f"no samples after the step at {step_at_s} s")
    ts = t[after] - step_at_s
    dy = y[after] - y[~after][-1] if (~after).any() else y[after]
    final = float(dy[ts >= (1.0 - FINAL_VALUE_FRACTION) * ts[-1]].mean())
    return ts, dy, final


def open_loop_step_metrics(t_s: ArrayLike, angle: ArrayLike, step_at_s: float, dp_kgcm2: float) -> dict[str, Any]:
    """An open-loop Δp step's T_L, T_A, their ratio (section 3.3) and the static gain, rad per kg/cm².

    A step too small to move the encoder (or one without samples after it) has no tangent: None.
    """
    ts, dy, final = step_response_after(t_s, angle, step_at_s)
    try:
        tangent = inflection_tangent(ts, dy, final)
    except ValueError:
        return {
            "T_L_s": None,
            "T_A_s": None,
            "TL_over_TA": None,
            "K_rad_per_kgcm2": final / dp_kgcm2 if dp_kgcm2 else None,
        }
    return {
        "T_L_s": tangent.T_L_s,
        "T_A_s": tangent.T_A_s,
        "TL_over_TA": tangent.T_L_s / tangent.T_A_s,
        "K_rad_per_kgcm2": final / dp_kgcm2 if dp_kgcm2 else None,
    }


def torque_step_metrics(
    t_s: ArrayLike,
    torque_meas_nm: ArrayLike,
    torque_ref_nm: ArrayLike,
    torque_est_nm: ArrayLike,
    step_times_s: Sequence[float],
) -> dict[str, Any]:
    """A torque step's inner-loop figures (Fig. 17) on the measured torque.

    ``T_T_s`` the mean of the per-step time constants ``T_T_per_step_s``, ``t90_per_step_s`` the
    times to 90 % of each step, ``torque_model_error_rms_nm`` the RMS of model (eq. 3) − measured.
    """
    tcs = reach_times_s(t_s, torque_meas_nm, torque_ref_nm, step_times_s, TIME_CONSTANT_FRACTION)
    valid = [v for v in tcs if v is not None]
    err = np.asarray(torque_est_nm, dtype=np.float64) - np.asarray(torque_meas_nm, dtype=np.float64)
    return {
        "T_T_s": float(np.mean(valid)) if valid else None,
        "T_T_per_step_s": tcs,
        "t90_per_step_s": reach_times_s(t_s, torque_meas_nm, torque_ref_nm, step_times_s, REACHED_FRACTION),
        "torque_model_error_rms_nm": _opt(math.sqrt(float((err * err).mean()))),
    }


def excitation_metrics(
    angle_rad: ArrayLike, dp_kgcm2: ArrayLike, dp_max_kgcm2: float = DP_LIMIT_KGCM2
) -> dict[str, Any]:
    """What an identification run excited: the angle's and the Δp command's peak and spread."""
    angle = np.asarray(angle_rad, dtype=np.float64)
    dp = np.asarray(dp_kgcm2, dtype=np.float64)
    if angle.size == 0:
        return {}
    return {
        "angle_peak_rad": float(np.max(np.abs(angle))),
        "angle_std_rad": float(np.std(angle)),
        "dp_peak_kgcm2": float(np.max(np.abs(dp))),
        "dp_std_kgcm2": float(np.std(dp)),
        "saturation_fraction": float(np.mean(np.abs(dp) >= dp_max_kgcm2 - 1e-9)),
    }
