"""Metrics against synthetic signals whose answers are known analytically."""

from __future__ import annotations

import json
import math
import time
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.experiments.metrics import (
    TIME_CONSTANT_FRACTION,
    compute_metrics,
    increment_std,
    mean_per_period,
    metric_keys,
    open_loop_step_metrics,
    peak_to_peak,
    reach_times_s,
    step_response_after,
    torque_step_metrics,
)

FS_HZ = 2000.0
DT_S = 1.0 / FS_HZ
# Step metrics from sampled data are exact to one sample period.
T_TOL_S = 1.01 * DT_S


def time_s(duration_s: float) -> np.ndarray:
    return np.arange(round(duration_s * FS_HZ)) / FS_HZ


def first_order(t: np.ndarray, tau_s: float) -> np.ndarray:
    return 1.0 - np.exp(-t / tau_s)


def second_order(t: np.ndarray, zeta: float, wn_rad_s: float) -> np.ndarray:
    """Unit step response of wn²/(s² + 2ζwn s + wn²), underdamped."""
    wd = wn_rad_s * math.sqrt(1.0 - zeta**2)
    return 1.0 - np.exp(-zeta * wn_rad_s * t) / math.sqrt(1.0 - zeta**2) * np.sin(wd * t + math.acos(zeta))


def no_dp(t: np.ndarray) -> np.ndarray:
    return np.zeros_like(t)


def test_first_order_step() -> None:
    tau_s = 0.1
    t = time_s(2.0)
    y = first_order(t, tau_s)
    m = compute_metrics(t, np.ones_like(t), y, no_dp(t), step_times_s=(0.0,))
    assert m["rise_time_s"] == pytest.approx(math.log(9.0) * tau_s, abs=T_TOL_S)  # 2.197 τ
    assert m["settling_time_s"] == pytest.approx(math.log(50.0) * tau_s, abs=T_TOL_S)  # 3.912 τ
    assert m["overshoot_pct"] == 0.0
    assert m["steady_state_error_rad"] == pytest.approx(0.0, abs=1e-7)
    # Whole-run integrals of e = exp(−t/τ) over 20 τ: τ, τ/2, τ² (trapezoid error ~dt²/(12τ²)).
    assert m["iae"] == pytest.approx(tau_s, rel=1e-5)
    assert m["ise"] == pytest.approx(tau_s / 2.0, rel=1e-5)
    assert m["itae"] == pytest.approx(tau_s**2, rel=1e-5)
    assert m["max_abs_error_rad"] == pytest.approx(1.0)
    (seg,) = m["segments"]
    assert seg["t_start_s"] == 0.0
    assert seg["target"] == 1.0
    assert seg["iae"] == m["iae"]
    assert seg["max_abs_error_rad"] == pytest.approx(1.0)


@pytest.mark.parametrize("zeta", [0.1, 0.261, 0.5, 0.7])
def test_second_order_overshoot(zeta: float) -> None:
    t = time_s(5.0)
    y = second_order(t, zeta, 20.0)
    m = compute_metrics(t, np.ones_like(t), y, no_dp(t), step_times_s=(0.0,))
    expected_pct = 100.0 * math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta**2))
    assert m["overshoot_pct"] == pytest.approx(expected_pct, abs=0.01)
    assert m["settling_time_s"] is not None
    # The 2 % envelope bound: settled no later than ln(50/√(1−ζ²))/(ζ wn).
    assert m["settling_time_s"] <= math.log(50.0 / math.sqrt(1.0 - zeta**2)) / (zeta * 20.0) + T_TOL_S


def test_negative_step_from_nonzero_start_after_hold() -> None:
    """Hold at 0.4 rad, step to −0.2 rad at 0.5 s; first-order and underdamped responses."""
    tau_s, t_step_s = 0.05, 0.5
    t = time_s(2.0)
    ref = np.where(t >= t_step_s, -0.2, 0.4)
    after = np.clip(t - t_step_s, 0.0, None)
    y = 0.4 - 0.6 * first_order(after, tau_s)
    m = compute_metrics(t, ref, y, no_dp(t), step_times_s=(t_step_s,))
    assert m["rise_time_s"] == pytest.approx(math.log(9.0) * tau_s, abs=T_TOL_S)
    assert m["settling_time_s"] == pytest.approx(math.log(50.0) * tau_s, abs=T_TOL_S)
    assert m["overshoot_pct"] == 0.0
    assert m["segments"][0]["target"] == -0.2

    zeta = 0.3
    y2 = 0.4 - 0.6 * second_order(after, zeta, 30.0)
    m2 = compute_metrics(t, ref, y2, no_dp(t), step_times_s=(t_step_s,))
    assert m2["overshoot_pct"] == pytest.approx(100.0 * math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta**2)), abs=0.01)


def test_three_step_run_worst_segment() -> None:
    steps = [(0.0, 0.5, 0.05, 0.0), (2.0, -0.3, 0.1, 0.003), (4.0, 0.1, 0.2, 0.0)]  # t, target, τ, offset
    t = time_s(6.0)
    ref = np.zeros_like(t)
    y = np.zeros_like(t)
    y_start = 0.0
    for k, (t_k, target, tau_s, offset) in enumerate(steps):
        t_next = steps[k + 1][0] if k + 1 < len(steps) else np.inf
        sel = (t >= t_k) & (t < t_next)
        final = target + offset
        ref[sel] = target
        y[sel] = final + (y_start - final) * np.exp(-(t[sel] - t_k) / tau_s)
        y_start = float(y[sel][-1])
    m = compute_metrics(t, ref, y, no_dp(t), step_times_s=[s[0] for s in steps])
    segs = m["segments"]
    assert [s["t_start_s"] for s in segs] == [0.0, 2.0, 4.0]
    assert [s["target"] for s in segs] == [0.5, -0.3, 0.1]
    assert segs[0]["rise_time_s"] == pytest.approx(math.log(9.0) * 0.05, abs=T_TOL_S)
    assert segs[2]["rise_time_s"] == pytest.approx(math.log(9.0) * 0.2, abs=T_TOL_S)
    assert segs[2]["settling_time_s"] == pytest.approx(math.log(50.0) * 0.2, abs=T_TOL_S)
    assert segs[1]["steady_state_error_rad"] == pytest.approx(-0.003, abs=1e-7)
    # Run level: the worst segment (largest τ), largest |sse| with its sign.
    assert m["rise_time_s"] == segs[2]["rise_time_s"]
    assert m["settling_time_s"] == max(s["settling_time_s"] for s in segs)
    assert m["overshoot_pct"] == 0.0
    assert m["steady_state_error_rad"] == segs[1]["steady_state_error_rad"]
    assert sum(s["iae"] for s in segs) == pytest.approx(m["iae"], rel=1e-12)  # segments tile the run


def test_unchanged_target_skipped_and_unfinished_steps_are_none() -> None:
    t = time_s(2.0)
    ref = np.ones_like(t)
    y = first_order(t, 0.05)
    m = compute_metrics(t, ref, y, no_dp(t), step_times_s=(0.0, 1.0))  # the reference does not change at 1 s
    assert m["segments"][1]["rise_time_s"] is None
    assert m["segments"][1]["steady_state_error_rad"] is None
    assert m["segments"][1]["iae"] is not None
    assert m["rise_time_s"] == m["segments"][0]["rise_time_s"]

    slow = 0.5 * first_order(t, 0.05)  # stops at half way: no 90 %, never settles
    m = compute_metrics(t, ref, slow, no_dp(t), step_times_s=(0.0,))
    assert m["rise_time_s"] is None
    assert m["settling_time_s"] is None
    assert m["overshoot_pct"] == 0.0
    assert m["steady_state_error_rad"] == pytest.approx(0.5, abs=1e-6)


@pytest.mark.parametrize("delay_s", [0.08, -0.05, 0.3])
def test_delayed_sine_phase_lag(delay_s: float) -> None:
    omega = 2.0
    t = time_s(10.0)
    ref = 0.15 * np.sin(omega * t)
    y = 0.01 + 0.12 * np.sin(omega * (t - delay_s))
    y[t < math.pi / omega] = 0.0  # a transient in the first period must not matter
    m = compute_metrics(t, ref, y, no_dp(t), sine_omega_rad_s=omega)
    assert m["phase_lag_deg"] == pytest.approx(math.degrees(omega * delay_s), abs=1e-9)
    assert m["delay_s"] == pytest.approx(delay_s, abs=1e-9)
    assert m["amplitude_ratio"] == pytest.approx(0.8, abs=1e-9)
    assert m["rise_time_s"] is None
    assert m["segments"] == []


def test_phase_lag_wraps() -> None:
    omega = 2.0
    t = time_s(10.0)
    ref = np.sin(omega * t)
    m = compute_metrics(t, ref, -ref, no_dp(t), sine_omega_rad_s=omega)  # 180° out of phase
    assert m["phase_lag_deg"] == pytest.approx(180.0, abs=1e-9)
    lag_deg = 200.0  # a 200° lag reads as a 160° lead
    y = np.sin(omega * t - math.radians(lag_deg))
    m = compute_metrics(t, ref, y, no_dp(t), sine_omega_rad_s=omega)
    assert m["phase_lag_deg"] == pytest.approx(lag_deg - 360.0, abs=1e-9)


def test_sine_too_short_is_none() -> None:
    t = time_s(5.0)  # one period of sin(2t) is π s: less than a period remains after the first
    m = compute_metrics(t, np.sin(2 * t), np.sin(2 * t), no_dp(t), sine_omega_rad_s=2.0)
    assert m["phase_lag_deg"] is None and m["delay_s"] is None and m["amplitude_ratio"] is None


def test_saturation_fraction() -> None:
    t = time_s(1.0)  # 2000 samples
    dp = np.zeros_like(t)
    dp[:100] = 2.0
    dp[100:150] = -2.0
    dp[150:160] = 2.0 - 0.5e-9  # within the tolerance: saturated
    dp[160:200] = 1.99  # not saturated
    m = compute_metrics(t, t, t, dp)
    assert m["saturation_fraction"] == pytest.approx(160 / 2000)
    m = compute_metrics(t, t, t, dp, dp_max_kgcm2=1.99)
    assert m["saturation_fraction"] == pytest.approx(200 / 2000)


def test_constant_error_integrals() -> None:
    c, duration_s = 0.05, 4.0
    t = 3.0 + np.linspace(0.0, duration_s, 8001)  # the run's start need not be 0
    m = compute_metrics(t, np.ones_like(t), np.full_like(t, 1.0 - c), no_dp(t))
    assert m["itae"] == pytest.approx(c * duration_s**2 / 2.0, rel=1e-12)
    assert m["iae"] == pytest.approx(c * duration_s, rel=1e-12)
    assert m["ise"] == pytest.approx(c**2 * duration_s, rel=1e-12)
    assert m["rms_error_rad"] == pytest.approx(c, rel=1e-12)
    assert m["max_abs_error_rad"] == pytest.approx(c, rel=1e-12)


def test_keys_json_and_units() -> None:
    t = time_s(10.0)
    ref = np.where(t >= 1.0, 2.0, 0.0)
    y = np.where(t >= 1.0, 2.0 * first_order(t - 1.0, 0.02), 0.0)
    y[5000] = np.nan  # a dropped sample: affected metrics become None, never NaN
    m = compute_metrics(t, ref, y, no_dp(t), step_times_s=(1.0,), sine_omega_rad_s=2.0, unit="nm")
    assert tuple(m) == metric_keys("nm")
    assert "max_abs_error_nm" in m and "steady_state_error_nm" in m
    text = json.dumps(m, allow_nan=False)
    assert json.loads(text) == m
    for v in [*(v for k, v in m.items() if k != "segments"), *m["segments"][0].values()]:
        assert v is None or type(v) is float
    assert m["iae"] is None


def test_without_steps_or_sine_everything_else_none() -> None:
    t = time_s(1.0)
    m = compute_metrics(t, np.zeros_like(t), np.zeros_like(t), no_dp(t))
    for key in ("rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error_rad"):
        assert m[key] is None
    assert m["segments"] == []
    assert m["phase_lag_deg"] is None
    assert m["iae"] == 0.0


def test_invalid_input() -> None:
    t = time_s(1.0)
    with pytest.raises(ValueError, match="response"):
        compute_metrics(t, t, t[:-1], no_dp(t))
    with pytest.raises(ValueError, match="at least 2"):
        compute_metrics(t[:1], t[:1], t[:1], t[:1])
    with pytest.raises(ValueError, match="settle_band"):
        compute_metrics(t, t, t, t, settle_band=0.0)


@settings(max_examples=30, deadline=None)
@given(
    scale=st.floats(0.01, 100.0) | st.floats(-100.0, -0.01),
    offset=st.floats(-10.0, 10.0),
)
def test_step_metrics_invariant_under_sign_and_offset(scale: float, offset: float) -> None:
    """Negative steps and non-zero starts give the same step metrics as the unit step."""
    t = time_s(1.0)
    y = second_order(t, 0.4, 25.0)
    ref = np.ones_like(t)
    base = compute_metrics(t, ref, y, no_dp(t), step_times_s=(0.0,))
    m = compute_metrics(t, offset + scale * ref, offset + scale * y, no_dp(t), step_times_s=(0.0,))
    assert m["rise_time_s"] == pytest.approx(base["rise_time_s"], abs=T_TOL_S)
    assert m["settling_time_s"] == pytest.approx(base["settling_time_s"], abs=T_TOL_S)
    assert m["overshoot_pct"] == pytest.approx(base["overshoot_pct"], rel=1e-6)


def test_fast_enough() -> None:
    """1000 runs fit a 20 s budget with room to spare (measured ~0.6 ms sine, ~0.5 ms 3 steps)."""
    t = time_s(10.0)
    sine = (t, 0.15 * np.sin(2 * t), 0.14 * np.sin(2 * (t - 0.05)), no_dp(t))
    ref3 = np.select([t < 3.3, t < 6.6], [0.5, -0.3], 0.2)
    y3 = second_order(t, 0.4, 25.0) * ref3  # near enough a step response in every segment
    steps = (t, ref3, y3, no_dp(t))

    def best_ms(args: tuple[np.ndarray, ...], **kw: Any) -> float:
        best = math.inf
        for _ in range(30):
            t0 = time.perf_counter()
            compute_metrics(*args, **kw)
            best = min(best, time.perf_counter() - t0)
        return best * 1e3

    assert best_ms(sine, sine_omega_rad_s=2.0) < 5.0
    assert best_ms(steps, step_times_s=(0.0, 3.3, 6.6)) < 5.0


# --- Figures of one run beyond compute_metrics' (the torque step, the open-loop step, windows) ---


def test_dp_chatter_is_the_std_of_the_per_tick_increments() -> None:
    t = time_s(1.0)
    dp = np.where(np.arange(t.size) % 2 == 0, 0.01, -0.01)  # ±0.02 each tick: increments +0.02, −0.02
    m = compute_metrics(t, t, t, dp)
    assert m["dp_chatter_kgcm2"] == pytest.approx(0.02, rel=1e-3)
    assert compute_metrics(t, t, t, np.full_like(t, 1.5))["dp_chatter_kgcm2"] == 0.0
    assert increment_std(np.linspace(0.0, 1.0, 11)) == pytest.approx(0.0, abs=1e-15)  # a ramp does not chatter


def test_reach_times_of_first_order_steps() -> None:
    """A first-order lag covers 63.2 % in τ and 90 % in ln(10) τ, per step, from the value before it."""
    tau_s = 0.025
    t = time_s(3.0)
    ref = np.select([t < 0.2, t < 1.2], [0.0, 1.0], -1.0)
    y = np.zeros_like(t)
    for t0, y0, target in ((0.2, 0.0, 1.0), (1.2, 1.0, -1.0)):
        on = t >= t0
        y[on] = target + (y0 - target) * np.exp(-(t[on] - t0) / tau_s)
    tcs = reach_times_s(t, y, ref, (0.2, 1.2), TIME_CONSTANT_FRACTION)
    assert tcs == [pytest.approx(tau_s, abs=T_TOL_S), pytest.approx(tau_s, abs=T_TOL_S)]
    t90 = reach_times_s(t, y, ref, (0.2, 1.2), 0.9)
    assert t90 == [pytest.approx(math.log(10.0) * tau_s, abs=T_TOL_S)] * 2


def test_reach_times_none_where_a_step_has_no_change_or_is_never_reached() -> None:
    t = time_s(2.0)
    ref = np.where(t >= 0.5, 1.0, 0.0)
    slow = np.where(t >= 0.5, 0.5, 0.0)  # stops at half the step
    assert reach_times_s(t, slow, ref, (0.5,), 0.9) == [None]
    assert reach_times_s(t, slow, ref, (0.5,), 0.4) == [pytest.approx(0.0, abs=T_TOL_S)]
    assert reach_times_s(t, np.zeros_like(t), np.zeros_like(t), (0.5,), 0.9) == [None]  # no change
    assert reach_times_s(t, slow, ref, (0.5, 5.0), 0.4)[1] is None  # a step after the run's end
    with pytest.raises(ValueError, match="fraction"):
        reach_times_s(t, slow, ref, (0.5,), 0.0)


def test_torque_step_metrics() -> None:
    tau_s = 0.03
    t = time_s(2.0)
    ref = np.where(t >= 0.5, 2.0, 0.0)
    meas = np.where(t >= 0.5, 2.0 * (1.0 - np.exp(-(t - 0.5) / tau_s)), 0.0)
    est = meas + 0.1  # the model off by 0.1 N·m throughout
    m = torque_step_metrics(t, meas, ref, est, (0.5,))
    assert m["T_T_s"] == pytest.approx(tau_s, abs=T_TOL_S)
    assert m["T_T_per_step_s"] == [m["T_T_s"]]
    assert m["t90_per_step_s"] == [pytest.approx(math.log(10.0) * tau_s, abs=T_TOL_S)]
    assert m["torque_model_error_rms_nm"] == pytest.approx(0.1)
    never = torque_step_metrics(t, np.zeros_like(t), ref, np.zeros_like(t), (0.5,))
    assert never["T_T_s"] is None and never["t90_per_step_s"] == [None]


def test_open_loop_step_of_a_critically_damped_lag() -> None:
    """y = K Δp (1 − (1 + t/τ) e^(−t/τ)): inflection at τ, so T_L = (3 − e) τ and T_A = e τ."""
    tau_s, gain, dp = 0.02, 0.4, 0.5
    t = time_s(1.5)
    since = np.clip(t - 0.1, 0.0, None)
    angle = 0.1 + gain * dp * (1.0 - (1.0 + since / tau_s) * np.exp(-since / tau_s))
    ts, dy, final = step_response_after(t, angle, 0.1)
    assert ts[0] == pytest.approx(0.0, abs=T_TOL_S) and dy[0] == pytest.approx(0.0, abs=1e-9)
    assert final == pytest.approx(gain * dp, rel=1e-6)  # the mean over the last 20 %, settled
    m = open_loop_step_metrics(t, angle, 0.1, dp)
    assert m["K_rad_per_kgcm2"] == pytest.approx(gain, rel=1e-6)
    assert m["T_L_s"] == pytest.approx((3.0 - math.e) * tau_s, rel=0.01)
    assert m["T_A_s"] == pytest.approx(math.e * tau_s, rel=0.01)
    assert m["TL_over_TA"] == pytest.approx(m["T_L_s"] / m["T_A_s"])
    assert open_loop_step_metrics(t, angle, 0.1, 0.0)["K_rad_per_kgcm2"] is None
    with pytest.raises(ValueError, match="after the step"):
        step_response_after(t, angle, 5.0)


def test_peak_to_peak_and_mean_per_period() -> None:
    t = time_s(10.0)
    period_s = math.pi  # ω = 2 rad/s
    x = 0.3 * np.sin(2 * t) + np.floor(t / period_s)  # a sine whose mean steps by 1 each period
    assert peak_to_peak(t, x, 0.0, period_s) == pytest.approx(0.6, rel=1e-4)
    means = mean_per_period(t, x, period_s)
    assert means == [pytest.approx(float(k), abs=1e-3) for k in range(3)]  # three full periods in 10 s
    with pytest.raises(ValueError, match="no samples"):
        peak_to_peak(t, x, 20.0, 21.0)
    with pytest.raises(ValueError, match="period_s"):
        mean_per_period(t, x, 0.0)
