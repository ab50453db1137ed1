"""The compiled control laws: output bounds, faults, bumpless transfer, anti-windup, rates."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.control.compiled import bumpless, feedforward, model_torque, reset_fault, tick
from app.control.gains import PRESETS, model_vector, resolve
from app.control.layout import N_CSTATE, N_MEAS, N_REF, C, Fault, Law, R, Y
from app.control.state import new_cstate, rest_measurement
from app.experiments.plans import RelayPlan
from app.experiments.program import apply_plan_gains
from drivers.params import JointParams
from drivers.sim.driver import SimHardware
from drivers.sim.params import PlantParams
from tests.app.loop_helpers import DT, Loop

P = JointParams()
M = model_vector(P)
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True, width=64)
LAWS = list(Law)
QUIET = PlantParams(pressure_noise=0.0, force_noise=0.0)


def _gains(law: Law) -> np.ndarray:
    if law == Law.RELAY:  # a relay plan's law: its d and ε come with the plan
        g = resolve("off")[1].to_vector()
        apply_plan_gains(RelayPlan().program(), g, False)
        return g
    name = {
        Law.PID: "pid-zn",
        Law.PI_PI: "pi-pi",
        Law.PI_MBPI: "pi-mbpi",
        Law.PI_MBPI_ADAPTIVE: "pi-mbpi-adaptive",
        Law.TORQUE: "torque",
        Law.P_ONLY: "p-only",
        Law.OFF: "off",
    }[law]
    return resolve(name)[1].to_vector()


@settings(max_examples=300, deadline=None)
@given(
    law=st.sampled_from(LAWS),
    ys=st.lists(st.lists(ANY_FLOAT, min_size=N_MEAS, max_size=N_MEAS), min_size=1, max_size=20),
    ref=st.lists(ANY_FLOAT, min_size=N_REF, max_size=N_REF),
    state=st.lists(st.floats(-1e6, 1e6), min_size=N_CSTATE, max_size=N_CSTATE),
)
def test_command_is_finite_and_bounded_whatever_the_inputs(
    law: Law, ys: list[list[float]], ref: list[float], state: list[float]
) -> None:
    cs = new_cstate()
    cs[:] = state
    cs[C.FAULT] = 0.0
    cs[C.LAW] = float(law)
    g = _gains(law)
    r = np.array(ref)
    for values in ys:
        y = np.array(values)
        dp = tick(cs, g, M, y, r, 0.0, DT)
        assert math.isfinite(dp) and abs(dp) <= P.dp_max
        if not np.all(np.isfinite(y)) or not np.all(np.isfinite(r)):
            assert cs[C.FAULT] != 0.0 and cs[C.LAW] == Law.OFF


@pytest.mark.parametrize("law", [Law.PID, Law.PI_PI, Law.PI_MBPI, Law.PI_MBPI_ADAPTIVE, Law.TORQUE])
def test_a_nan_reading_trips_and_stays_latched(law: Law) -> None:
    cs = new_cstate()
    g = _gains(law)
    y = rest_measurement()
    r = np.zeros(N_REF)
    bumpless(cs, int(law), g, M, y, r)
    tick(cs, g, M, y, r, 0.0, DT)
    bad = y.copy()
    bad[Y.P1] = math.nan
    tick(cs, g, M, bad, r, 1.0, DT)
    assert cs[C.FAULT] == Fault.SENSOR_NAN and cs[C.LAW] == Law.OFF
    for _ in range(10):  # good readings again: still off, nothing resumes by itself
        tick(cs, g, M, y, r, 1.0, DT)
    assert cs[C.LAW] == Law.OFF
    bumpless(cs, int(law), g, M, y, r)  # switching on is refused while latched
    assert cs[C.LAW] == Law.OFF
    reset_fault(cs)
    assert cs[C.FAULT] == 0.0 and cs[C.LAW] == Law.OFF
    bumpless(cs, int(law), g, M, y, r)
    assert cs[C.LAW] == law


def test_the_safe_state_ramps_dp_to_zero_at_the_off_rate() -> None:
    cs = new_cstate()
    cs[C.DP] = 1.5  # a command on the valves when the trip comes
    g = _gains(Law.OFF)
    y = rest_measurement()
    r = np.zeros(N_REF)
    cmds = [tick(cs, g, M, y, r, 0.0, DT) for _ in range(2000)]
    rate = np.abs(np.diff([1.5, *cmds])) / DT
    assert rate.max() <= 4.0 + 1e-9  # kg/cm² per s, no step
    assert cmds[-1] == 0.0
    assert cmds[int(1.5 / 4.0 / DT) + 1] == 0.0  # reached zero when the ramp says


def test_leaving_the_joint_limits_trips() -> None:
    cs = new_cstate()
    g = _gains(Law.PID)
    y = rest_measurement(P.angle_limit_rad - 0.01)
    bumpless(cs, int(Law.PID), g, M, y, np.zeros(N_REF))
    tick(cs, g, M, y, np.zeros(N_REF), 0.0, DT)
    assert cs[C.FAULT] == Fault.ANGLE_LIMIT


def _hold(angle: float):
    def fn(t: float, ref: np.ndarray) -> None:
        ref[:] = 0.0
        ref[R.ANGLE] = angle

    return fn


@pytest.mark.parametrize(
    "target", ["pid-chr", "pi-pi", "pi-mbpi", "pi-mbpi-paper", "pi-mbpi-adaptive", "torque", "off", "pid-zn"]
)
def test_switching_at_rest_is_bumpless(target: str) -> None:
    # Noise-free sensors isolate the switch from the new law's own response to sensor noise.
    loop = Loop(SimHardware(QUIET, seed=3), "pid-zn")
    loop.run(3.0, _hold(0.3))  # at rest at 0.3 rad, holding Δp against the stiffness
    before = loop.dp
    assert abs(before) > 0.5  # the test means something only with a command to keep
    loop.use(target)
    after = loop.step(_hold(0.3))
    assert abs(after - before) < 0.01
    if target != "off":  # and no runaway after it (single encoder-count kicks aside)
        more = loop.run(0.05, _hold(0.3))
        assert np.median(np.abs(more - before)) < 0.05


def test_retuning_in_motion_is_bumpless() -> None:
    loop = Loop(SimHardware(QUIET, seed=1), "pi-mbpi")

    def sine(t: float, ref: np.ndarray) -> None:
        ref[:] = 0.0
        ref[R.ANGLE] = 0.15 * math.sin(2 * t)
        ref[R.VEL] = 0.3 * math.cos(2 * t)

    loop.run(1.0, sine)
    before = loop.dp
    loop.use("pi-mbpi", {"Kp_pos": 6.0, "Kp_tau": 1.5})
    after = loop.step(sine)
    assert abs(after - before) < 0.01


def test_pid_derivative_acts_on_the_measurement_not_the_reference() -> None:
    cs = new_cstate()
    g = _gains(Law.PID)
    y = rest_measurement()
    r = np.zeros(N_REF)
    bumpless(cs, int(Law.PID), g, M, y, r)
    tick(cs, g, M, y, r, 0.0, DT)
    r[R.ANGLE] = 0.1
    dp = tick(cs, g, M, y, r, DT, DT)
    assert cs[C.DTERM] == 0.0  # no derivative kick from the reference step
    assert dp == pytest.approx(0.4 * 0.1, rel=1e-9)  # P only: the integral enters next tick
    dp2 = tick(cs, g, M, y, r, 2 * DT, DT)
    assert dp2 == pytest.approx(0.4 * 0.1 + 7.0 * 0.1 * DT, rel=1e-9)


def test_pid_integral_does_not_wind_up_while_saturated() -> None:
    hw = SimHardware(PlantParams(), seed=0)
    loop = Loop(hw, "pid-zn")
    hw.clamp(0.0)  # the joint cannot follow: the error persists and Δp saturates
    loop.run(2.0, _hold(1.0))
    assert loop.dp == P.dp_max
    assert loop.cs[C.I_PID] <= P.dp_max  # conditional integration stopped the integral
    hw.clamp(None)
    cmds = loop.run(0.01, _hold(-0.2))  # the error reverses
    assert cmds[-1] < P.dp_max - 0.5  # leaves saturation at once, no unwinding delay


def test_the_outer_loop_runs_every_ratio_ticks() -> None:
    loop = Loop(SimHardware(seed=0), "pi-mbpi")

    def sine(t: float, ref: np.ndarray) -> None:
        ref[:] = 0.0
        ref[R.ANGLE] = 0.15 * math.sin(2 * t)

    refs = []
    for _ in range(200):
        loop.step(sine)
        refs.append(loop.cs[C.TAU_REF])
    changes = np.flatnonzero(np.diff(refs) != 0.0) + 1
    assert changes.size > 10
    assert np.all(changes % 10 == 0)  # 2 kHz inner, 200 Hz outer


def test_torque_mode_tracks_a_torque_reference_on_the_clamped_joint() -> None:
    hw = SimHardware(seed=0)
    loop = Loop(hw, "torque")
    hw.clamp(0.0)

    def torque(t: float, ref: np.ndarray) -> None:
        ref[:] = 0.0
        ref[R.TORQUE] = 1.0

    loop.run(1.0, torque)
    assert loop.y[Y.TORQUE] == pytest.approx(1.0, abs=0.05)  # measured (F2 − F1) r


def test_model_torque_is_eq3_with_damping_opposing_motion() -> None:
    phi, vel, dp = 0.2, 1.5, 0.7
    expected = P.A * P.r**2 * phi + P.B * P.r * dp - P.C * vel**3 - P.D * vel
    assert model_torque(M, phi, vel, dp) == pytest.approx(expected, rel=1e-12)
    assert model_torque(M, 0.0, 1.0, 0.0) < 0.0  # damping opposes a positive velocity


def test_feedforward_inverts_the_model_on_a_trajectory() -> None:
    """Driving the linear model (eqs. 3–5 with the PCU lag) with the feedforward tracks the sine."""
    t = np.arange(0, 10, DT)
    a, w = 0.15, 2.0
    ref = np.zeros((t.size, N_REF))
    ref[:, R.ANGLE] = a * np.sin(w * t)
    ref[:, R.VEL] = a * w * np.cos(w * t)
    ref[:, R.ACC] = -a * w * w * np.sin(w * t)
    ref[:, R.JERK] = -a * w**3 * np.cos(w * t)
    phi, vel = 0.0, a * w
    dp_act = (P.J * ref[0, R.ACC] + P.D * ref[0, R.VEL] - P.A * P.r**2 * ref[0, R.ANGLE]) / (P.B * P.r)
    err = []
    for k in range(t.size):
        _, dp_cmd = feedforward(M, ref[k])
        tau = P.A * P.r**2 * phi + P.B * P.r * dp_act - P.C * vel**3 - P.D * vel
        vel += DT * tau / P.J
        phi += DT * vel
        dp_act += DT * (dp_cmd - dp_act) / P.T_C
        err.append(abs(phi - ref[min(k + 1, t.size - 1), R.ANGLE]))
    assert max(err) < 0.003  # rad, against 0.15 rad of amplitude


def test_every_preset_validates_and_names_its_law() -> None:
    for name, spec in PRESETS.items():
        _, gains = resolve(name)
        assert gains.model_dump().keys() >= spec.gains.keys()


@pytest.mark.parametrize(
    ("overrides", "field"),
    [({"Kp": math.nan}, "Kp"), ({"Kp": -1.0}, "Kp"), ({"Tf": 0.0}, "Tf"), ({"bogus": 1.0}, "bogus")],
)
def test_bad_gains_are_refused_naming_the_field(overrides: dict[str, float], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        resolve("pid-zn", overrides)


def test_the_relay_switches_on_the_error_with_hysteresis_around_the_static_dp() -> None:
    g = _gains(Law.RELAY)
    cs = new_cstate()
    y = rest_measurement()
    ref = np.zeros(N_REF)
    ref[R.ANGLE] = 0.2
    bumpless(cs, int(Law.RELAY), g, M, y, ref)
    _, dp_static = feedforward(M, ref)  # what holds 0.2 rad against the muscles' stiffness
    d, eps = RelayPlan().relay_dp_kgcm2, RelayPlan().hysteresis_rad
    sides = []
    for angle in (0.0, 0.2 - eps / 2, 0.2 + eps / 2, 0.2 + 2 * eps, 0.2 + eps / 2, 0.2 - 2 * eps):
        y[Y.ANGLE] = angle
        sides.append(round((tick(cs, g, M, y, ref, 0.0, DT) - dp_static) / d))
    assert sides == [1, 1, 1, -1, -1, 1]  # inside ±ε it keeps its side


def _sine(t: float, ref: np.ndarray) -> None:
    ref[:] = 0.0
    ref[R.ANGLE] = 0.3 * math.sin(3 * t)
    ref[R.VEL] = 0.9 * math.cos(3 * t)
    ref[R.ACC] = -2.7 * math.sin(3 * t)
    ref[R.JERK] = -8.1 * math.cos(3 * t)


@pytest.mark.parametrize(
    ("plant", "theta_a"),
    [(PlantParams(), 1.0), (PlantParams(B=P.B * 1.2), 1 / 1.2), (PlantParams(A=P.A * 0.8, B=P.B * 1.2), 0.8 / 1.2),
     (PlantParams(J=0.036), 1.0)],
)  # fmt: skip
def test_the_adaptive_law_estimates_the_actuators_ratio_and_friction(plant: PlantParams, theta_a: float) -> None:
    """A r² over the model's, with B r the model's: the rig's A/B ratio (what the fixed law gets
    wrong); and the tube's friction (0.15 N·m), even with the load's J unknown to it."""
    loop = Loop(SimHardware(plant, seed=2), "pi-mbpi-adaptive")
    assert (loop.cs[C.TH_A], loop.cs[C.TH_F]) == (1.0, 0.0)  # starts at the model, no friction
    loop.run(8.0, _sine)
    assert loop.cs[C.TH_A] == pytest.approx(theta_a, abs=0.04)
    assert loop.cs[C.TH_F] == pytest.approx(plant.hysteresis, abs=0.05)  # B r off by 20 %: 0.11
    assert loop.cs[C.ADAPT_N] > 8000


def test_the_adaptive_estimate_holds_at_rest_and_stays_in_its_range() -> None:
    loop = Loop(SimHardware(PlantParams(A=P.A * 0.8, B=P.B * 1.2), seed=2), "pi-mbpi-adaptive")
    loop.use("pi-mbpi-adaptive", {"adapt_spread": 0.2})
    loop.run(6.0, _sine)
    assert loop.cs[C.TH_A] == pytest.approx(0.8)  # the rig's 0.67 lies outside ±20 %: held at the bound
    loop.run(2.0, _hold(0.1))  # settle, then rest
    held = loop.cs[[C.TH_A, C.TH_F, C.ADAPT_N, C.P_AA, C.P_FF]].copy()
    loop.run(3.0, _hold(0.1))
    np.testing.assert_array_equal(loop.cs[[C.TH_A, C.TH_F, C.ADAPT_N, C.P_AA, C.P_FF]], held)  # frozen at rest


def test_the_adaptive_estimate_falls_back_to_the_model_on_a_non_finite_value() -> None:
    from app.control._adapt import estimator_step

    loop = Loop(SimHardware(QUIET, seed=1), "pi-mbpi-adaptive")
    loop.run(0.5, _sine)
    loop.cs[C.P_FF] = math.inf  # a covariance gone bad (as no finite input makes it)
    loop.cs[C.F_PHI_D] = 1.0  # the joint moving: the estimator updates this tick
    estimator_step(loop.cs, loop.g, loop.m, loop.y, DT)
    assert (loop.cs[C.TH_A], loop.cs[C.TH_F], loop.cs[C.P_AA], loop.cs[C.P_FF]) == (1.0, 0.0, 1.0, 1.0)
    assert math.isfinite(loop.step(_sine))


def test_a_retune_keeps_the_estimate_and_a_switch_starts_at_the_model() -> None:
    loop = Loop(SimHardware(PlantParams(B=P.B * 1.2), seed=2), "pi-mbpi-adaptive")
    loop.run(4.0, _sine)
    learned = loop.cs[C.TH_A]
    assert learned < 0.9
    loop.use("pi-mbpi-adaptive", {"Kp_pos": 10.0})
    assert loop.cs[C.TH_A] == learned
    loop.use("pi-mbpi")
    loop.use("pi-mbpi-adaptive")
    assert loop.cs[C.TH_A] == 1.0


def test_the_adaptive_laws_verdict_covers_its_estimates_range() -> None:
    """The gate judges the loop with the estimate frozen anywhere in its range: gains stable on the
    model but not at the range's edge are refused; a narrower range lets them through."""
    from app.analysis.summary import stability_of

    gains = resolve("pi-mbpi-adaptive")[1].model_dump()
    verdict = stability_of(Law.PI_MBPI_ADAPTIVE, gains, P)
    points = verdict["estimate_range"]["points"]
    assert verdict["stable"] and [p["A_ratio"] for p in points] == pytest.approx([0.5, 0.75, 1.0, 1.25, 1.5])
    # A r² estimated 80 % too stiff leaves a negative stiffness of 0.8 |A r²| ≈ 6.8 N·m/rad in the
    # loop: an outer Kp_pos of 6 is stable on the model and over ±50 %, not over ±80 %.
    cascade = {k: v for k, v in gains.items() if k not in ("forget_s", "adapt_hz", "adapt_spread")}
    fast = {**gains, "Kp_pos": 6.0}
    assert stability_of(Law.PI_MBPI, {**cascade, "Kp_pos": 6.0}, P)["stable"]
    assert stability_of(Law.PI_MBPI_ADAPTIVE, fast, P)["stable"]
    wide = stability_of(Law.PI_MBPI_ADAPTIVE, {**fast, "adapt_spread": 0.8}, P)
    assert not wide["stable"]
    narrow = stability_of(Law.PI_MBPI_ADAPTIVE, {**fast, "adapt_spread": 0.0}, P)
    assert narrow["stable"]
    worst = max(wide["estimate_range"]["points"], key=lambda p: p["spectral_radius"])
    assert not worst["stable"] and wide["sampled"]["spectral_radius"] == worst["spectral_radius"]


@pytest.mark.parametrize("target", ["pi-mbpi", "torque", "pi-pi"])
def test_switching_away_from_a_converged_estimate_is_bumpless(target: str) -> None:
    """The adaptive law's torque estimate differs from the model's once it has learnt: leaving it
    balances the next law on the torque that law computes, not on the estimate's."""
    loop = Loop(SimHardware(PlantParams(B=P.B * 1.2, pressure_noise=0.0, force_noise=0.0), seed=2), "pi-mbpi-adaptive")
    loop.run(6.0, _sine)
    assert loop.cs[C.TH_A] < 0.9  # learnt: its torque estimate is off the model's by 10 % of A r² φ
    loop.run(1.0, _hold(0.3))
    before = loop.dp
    loop.use(target)
    after = loop.step(_hold(0.3))
    assert abs(after - before) < 0.03, (before, after)


def test_a_retune_that_narrows_the_range_brings_the_estimate_into_it() -> None:
    loop = Loop(SimHardware(PlantParams(A=P.A * 0.8, B=P.B * 1.2), seed=2), "pi-mbpi-adaptive")
    loop.run(6.0, _sine)
    assert loop.cs[C.TH_A] < 0.75  # the rig's 0.67
    loop.use("pi-mbpi-adaptive", {"adapt_spread": 0.1})
    assert loop.cs[C.TH_A] == pytest.approx(0.9)  # at once, the joint at rest or not
    loop.run(1.0, _hold(0.0))
    assert loop.cs[C.TH_A] >= 0.9 - 1e-12


def test_on_a_rig_with_force_sensors_the_estimate_needs_no_inertia() -> None:
    """adapt_sensors 1: the measured net torque replaces J₀ φ̈, so the 0.8 kg load (J 4.2 × the
    model's) biases nothing: right within the first second, where the encoder's regression is
    still 20 % off; without torque measured (NaN) the estimate holds."""
    plant = PlantParams(B=P.B * 1.2, J=0.036)
    errors = {}
    for sensors in (0, 1):
        loop = Loop(SimHardware(plant, seed=2), "pi-mbpi-adaptive")
        loop.use("pi-mbpi-adaptive", {"adapt_sensors": sensors})
        loop.run(1.0, _sine)
        errors[sensors] = abs(loop.cs[C.TH_A] - 1 / 1.2)
    assert errors[1] < 0.01 < 0.1 < errors[0], errors
    from app.control._adapt import estimator_step

    before = loop.cs[[C.TH_A, C.ADAPT_N]].copy()
    loop.y[Y.TORQUE] = math.nan
    estimator_step(loop.cs, loop.g, loop.m, loop.y, DT)
    np.testing.assert_array_equal(loop.cs[[C.TH_A, C.ADAPT_N]], before)
