"""The simulated plant against the paper's models (eqs. 3–8) and the testbed's physics.

Open-loop runs at the 2 kHz tick, through SimHardware or the compiled plant directly; the
linear references come from app.analysis.linear (python-control).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import control as ct
import numpy as np
import pytest
from pydantic import ValidationError

from app.analysis.linear import joint_tf, pcu_tf
from drivers.params import DP_LIMIT_KGCM2, JointParams
from drivers.protocol import S
from drivers.sim import plant as _plant
from drivers.sim.driver import SimHardware
from drivers.sim.params import P, PlantParams
from tests.drivers.sim_helpers import (
    PERIOD_S,
    Vec,
    crossings,
    peak_times,
    plant_params,
    quiet_params,
    run_hw,
    run_plant,
)

DEFAULT = PlantParams()
ENC_STEP_RAD = 2.0 * math.pi / DEFAULT.encoder_steps


def ticks(duration_s: float) -> int:
    return round(duration_s / PERIOD_S)


def linear_angle(p: PlantParams, dp_kgcm2: float, n_ticks: int) -> Vec:
    """Eq. 4 × eq. 8 (python-control) response to a Δp step, at the sample times 0, T, …, nT."""
    t = np.arange(n_ticks + 1) * PERIOD_S
    response = ct.step_response(pcu_tf(p) * joint_tf(p) * dp_kgcm2, T=t)
    return np.asarray(response.outputs, dtype=float).reshape(-1)


def torque_nm(frames: Vec, p: PlantParams) -> Vec:
    """The torque the force sensors give: τ = (F₂ − F₁) r."""
    return (frames[:, S.F2] - frames[:, S.F1]) * p.r


def dp_actual(frames: Vec) -> Vec:
    """The Δp the muscles hold, from the pressure sensors (p₁,₂ = p0 ∓ Δp)."""
    return 0.5 * (frames[:, S.P2] - frames[:, S.P1])


# -- small-signal match to eqs. 3, 4, 8 ---------------------------------------------------


SMALL_DP = 0.05  # kg/cm²: φ stays near 0.02 rad, where eq. 2's φ²Δp term is negligible


def test_small_step_matches_pcu_times_joint_model(quiet_sim: SimHardware) -> None:
    p = quiet_sim.params
    n = ticks(6.0 * p.T_C)
    angle = run_hw(quiet_sim, SMALL_DP, n)[:, S.ANGLE_TRUE]
    ref = linear_angle(p, SMALL_DP, n)
    final = p.K_J * SMALL_DP
    err = np.abs(angle - ref)
    assert np.max(err) < 0.02 * final, f"max error {np.max(err) / final:.2%} of the final value"
    assert angle[-1] == pytest.approx(ref[-1], rel=0.01)  # and it really got there


def test_friction_spoils_the_small_signal_match(sim_factory: Callable[..., SimHardware]) -> None:
    # Same step with the default friction (F_c comparable to B r Δp): the joint barely moves.
    p = quiet_params(hysteresis=DEFAULT.hysteresis)
    n = ticks(6.0 * p.T_C)
    angle = run_hw(sim_factory(p), SMALL_DP, n)[:, S.ANGLE_TRUE]
    ref = linear_angle(p, SMALL_DP, n)
    assert np.max(np.abs(angle - ref)) > 0.1 * p.K_J * SMALL_DP


# -- hysteresis ---------------------------------------------------------------------------

SWEEP_AMP_KGCM2 = 1.0
SWEEP_RATE_KGCM2_S = 0.05  # 1 kg/cm² per 20 s: quasi-static (see the width tolerance below)


def triangle(amp: float, rate: float, n_ticks: int) -> Vec:
    """0 → +amp → −amp → +amp …: a triangular Δp sweep at a constant rate."""
    t = np.arange(n_ticks) * PERIOD_S
    period = 4.0 * amp / rate
    phase = (t / period) % 1.0
    return amp * np.where(phase < 0.25, 4.0 * phase, np.where(phase < 0.75, 2.0 - 4.0 * phase, 4.0 * phase - 4.0))


def sweep_loop(p: PlantParams) -> tuple[Vec, Vec]:
    """One full cycle (after the first quarter) of angle vs. the muscles' actual Δp."""
    quarter = ticks(SWEEP_AMP_KGCM2 / SWEEP_RATE_KGCM2_S)
    states = run_plant(p.to_array(), triangle(SWEEP_AMP_KGCM2, SWEEP_RATE_KGCM2_S, 5 * quarter), 5 * quarter)
    cycle = states[quarter : 5 * quarter + 1]
    return cycle[:, _plant.X.PHI], 0.5 * (cycle[:, _plant.X.P2] - cycle[:, _plant.X.P1])


def loop_width_at_zero_dp(phi: Vec, dp: Vec) -> float:
    """Angle on the falling branch minus angle on the rising branch, where the actual Δp is 0."""
    _, direction, phi_at = crossings(dp, phi)
    falling = phi_at[direction < 0]
    rising = phi_at[direction > 0]
    assert falling.size == 1 and rising.size == 1
    return float(falling[0] - rising[0])


@pytest.mark.parametrize("fc_nm", [DEFAULT.hysteresis, 2.0 * DEFAULT.hysteresis])
def test_hysteresis_loop_width_is_coulomb_level_over_stiffness(fc_nm: float) -> None:
    p = quiet_params(hysteresis=fc_nm)
    phi, dp = sweep_loop(p)
    # Quasi-statically A r² φ + B r Δp ∓ F_c − D φ̇ = 0, and at Δp = 0 the torque is exactly
    # linear in φ (eq. 2), so the branches lie 2 F_c / |A r²| apart, widened by the viscous
    # 2 D |φ̇| / |A r²| with |φ̇| ≈ K_J · rate (≈ 2 % of the F_c = 0.15 width); the Dahl state is
    # saturated (the swing between reversal and Δp = 0 is ≫ F_c/σ). Hence 5 %.
    expected = 2.0 * fc_nm / abs(p.stiffness_nm_per_rad)
    width = loop_width_at_zero_dp(phi, dp)
    assert width == pytest.approx(expected, rel=0.05)
    # The loop is run clockwise in (Δp, φ): B r ∮ Δp dφ > 0 is the work the pressure does on the
    # joint per cycle. The spring gives it back; Coulomb friction dissipates F_c per radian of
    # travel, twice the swing per cycle (viscous drag adds ~2 %).
    work = p.torque_gain_nm_per_kgcm2 * float(np.trapezoid(dp, phi))
    assert work > 0.0
    assert work == pytest.approx(2.0 * fc_nm * float(np.ptp(phi)), rel=0.05)


def test_no_hysteresis_no_loop() -> None:
    phi, dp = sweep_loop(quiet_params())
    assert abs(loop_width_at_zero_dp(phi, dp)) < ENC_STEP_RAD
    # What is left is viscous drag: a few % of what the default friction would dissipate.
    work = DEFAULT.torque_gain_nm_per_kgcm2 * float(np.trapezoid(dp, phi))
    assert abs(work) < 0.05 * 2.0 * DEFAULT.hysteresis * float(np.ptp(phi))


# -- integration accuracy -----------------------------------------------------------------

FINE_SUBSTEPS = 1000  # 2 MHz
HALF_ENC_STEP_RAD = 0.5 * ENC_STEP_RAD  # π/8000


def step_angle(substeps: int, dp_kgcm2: float, duration_s: float = 0.5) -> Vec:
    pp = plant_params(substeps=substeps).to_array()
    return run_plant(pp, dp_kgcm2, ticks(duration_s))[:, _plant.X.PHI]


@pytest.mark.parametrize(
    "dp_kgcm2",
    [
        0.5,
        1.0,
        2.0,
    ],
)
def test_default_integration_within_half_an_encoder_step(dp_kgcm2: float) -> None:
    assert DEFAULT.substeps / PERIOD_S >= 10_000.0
    err = np.max(np.abs(step_angle(DEFAULT.substeps, dp_kgcm2) - step_angle(FINE_SUBSTEPS, dp_kgcm2)))
    assert err < HALF_ENC_STEP_RAD, f"{err:.3g} rad"


def test_integration_converges() -> None:
    dp = 1.0
    fine = step_angle(FINE_SUBSTEPS, dp)
    errs = [np.max(np.abs(step_angle(n, dp) - fine)) for n in (DEFAULT.substeps, 2 * DEFAULT.substeps)]
    assert errs[1] < errs[0] / 1.6  # halving the step at least ~halves the error (first order)


# -- determinism and sensors ----------------------------------------------------------------


def chirp(n_ticks: int) -> Vec:
    t = np.arange(n_ticks) * PERIOD_S
    return 1.5 * np.sin(2.0 * math.pi * (1.0 + 4.0 * t) * t)


def test_same_seed_same_frames(sim_factory: Callable[..., SimHardware]) -> None:
    n = 600
    a = run_hw(sim_factory(seed=7), chirp(n), n)
    b = run_hw(sim_factory(seed=7), chirp(n), n)
    np.testing.assert_array_equal(a, b)


def test_other_seed_other_noise_same_motion(sim_factory: Callable[..., SimHardware]) -> None:
    n = 600
    a = run_hw(sim_factory(seed=7), chirp(n), n)
    b = run_hw(sim_factory(seed=8), chirp(n), n)
    for ch in (S.P1, S.P2, S.F1, S.F2):
        assert np.all(a[:, ch] != b[:, ch])
    # Sensor noise does not feed back into the plant: same true and encoder angle, same clock.
    for ch in (S.ANGLE_TRUE, S.ANGLE, S.DEVICE_T):
        np.testing.assert_array_equal(a[:, ch], b[:, ch])
    assert np.ptp(a[:, S.ANGLE_TRUE]) > 100.0 * ENC_STEP_RAD  # it did move


def test_device_clock_counts_the_periods(sim: SimHardware) -> None:
    n = 400
    frames = run_hw(sim, 0.0, n)
    np.testing.assert_allclose(frames[:, S.DEVICE_T], np.arange(n + 1) * PERIOD_S, rtol=0, atol=1e-12)
    assert sim.time_s == pytest.approx(n * PERIOD_S)


def test_encoder_quantizes_to_its_steps(sim: SimHardware) -> None:
    frames = run_hw(sim, 1.0, ticks(0.5))
    res = 2.0 * math.pi / sim.params.encoder_steps
    steps = frames[:, S.ANGLE] / res
    np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-9)
    assert np.max(np.abs(frames[:, S.ANGLE] - frames[:, S.ANGLE_TRUE])) <= 0.5 * res * (1.0 + 1e-9)
    assert np.unique(np.round(steps)).size > 100  # many distinct steps were crossed


def test_coarser_encoder(sim_factory: Callable[..., SimHardware]) -> None:
    coarse = sim_factory(plant_params(encoder_steps=500))
    frames = run_hw(coarse, 1.0, ticks(0.3))
    res = 2.0 * math.pi / 500
    steps = frames[:, S.ANGLE] / res
    np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-9)
    assert np.max(np.abs(frames[:, S.ANGLE] - frames[:, S.ANGLE_TRUE])) <= 0.5 * res * (1.0 + 1e-9)


@pytest.mark.parametrize(("sigma_p", "sigma_f"), [(DEFAULT.pressure_noise, DEFAULT.force_noise), (0.02, 1.0)])
def test_sensor_noise_has_the_configured_sigma(
    sim_factory: Callable[..., SimHardware], sigma_p: float, sigma_f: float
) -> None:
    # At rest nothing moves, so the spread of repeated reads is the noise alone.
    sim = sim_factory(plant_params(pressure_noise=sigma_p, force_noise=sigma_f))
    p = sim.params
    n = 3000
    frames = np.array([run_hw(sim, 0.0, 0)[0] for _ in range(n)])
    f_rest = _plant.muscle_forces(0.0, p.p0, p.p0, p.to_array())[0]
    for ch, sigma, truth in (
        (S.P1, sigma_p, p.p0),
        (S.P2, sigma_p, p.p0),
        (S.F1, sigma_f, f_rest),
        (S.F2, sigma_f, f_rest),
    ):
        x = frames[:, ch]
        assert np.std(x) == pytest.approx(sigma, rel=0.2)
        assert abs(np.mean(x) - truth) < 5.0 * sigma / math.sqrt(n)  # unbiased
    assert abs(np.corrcoef(frames[:, S.P1], frames[:, S.P2])[0, 1]) < 0.1  # independent sensors


def accel_torque_nm(frames: Vec, p: PlantParams) -> Vec:
    """J φ̈ from the true angle by central second differences, at frames 1 … n−1."""
    phi = frames[:, S.ANGLE_TRUE]
    return p.J * (phi[2:] - 2.0 * phi[1:-1] + phi[:-2]) / PERIOD_S**2


def test_force_sensors_see_the_torque_that_accelerates_the_joint(sim_factory: Callable[..., SimHardware]) -> None:
    # Noise-free first: (F₂ − F₁) r includes damping and friction, so it is J φ̈ (eq. 5), not only
    # the muscles' elastic torque (which differs by D φ̇ + z, tenths of a N·m here).
    p = plant_params(pressure_noise=0.0, force_noise=0.0)
    frames = run_hw(sim_factory(p), 1.0, ticks(0.5))
    j_acc = accel_torque_nm(frames, p)
    tau = torque_nm(frames, p)[1:-1]
    assert np.max(np.abs(tau - j_acc)) < 0.01 * np.max(np.abs(j_acc))
    elastic = np.array([_plant.static_torque(f[S.ANGLE_TRUE], 0.5 * (f[S.P2] - f[S.P1]), p.to_array()) for f in frames])
    assert np.max(np.abs(elastic[1:-1] - j_acc)) > 0.1 * np.max(np.abs(j_acc))


def test_force_sensor_torque_matches_within_noise(sim: SimHardware) -> None:
    p = sim.params
    frames = run_hw(sim, 1.0, ticks(0.5))
    residual = torque_nm(frames, p)[1:-1] - accel_torque_nm(frames, p)
    sigma_tau = math.sqrt(2.0) * p.force_noise * p.r  # two independent force sensors
    assert np.std(residual) == pytest.approx(sigma_tau, rel=0.2)
    assert abs(np.mean(residual)) < 5.0 * sigma_tau / math.sqrt(residual.size)


@pytest.mark.parametrize("omega_rad_s", [-20.0, -1.0, 0.5, 10.0])
def test_damping_opposes_motion_with_eq3s_c_and_d(omega_rad_s: float) -> None:
    # At rest angle and pressure the only torque is eq. 3's C φ̇³ + D φ̇, with the sign that
    # opposes motion (NOTES item 1); the cubic term dominates at high speed.
    p = quiet_params()
    pp = p.to_array()
    x = _plant.new_state(pp)
    x[_plant.X.OMEGA] = omega_rad_s
    out = np.empty_like(x)
    _plant.sense(x, pp, np.zeros(_plant.N_NOISE), 0, out)
    tau = (out[S.F2] - out[S.F1]) * p.r
    assert tau == pytest.approx(-(p.C * omega_rad_s**3 + p.D * omega_rad_s), rel=1e-9)


def test_free_motion_loses_energy() -> None:
    # Launched from rest angle, the frictionless joint's mechanical energy (kinetic + the
    # muscles' spring, exactly ½|A r²|φ² at Δp = 0 while both pull) never grows.
    p = quiet_params()
    x = _plant.new_state(p.to_array())
    x[_plant.X.OMEGA] = 20.0
    states = run_plant(p.to_array(), 0.0, ticks(0.5), x)
    phi, omega = states[:, _plant.X.PHI], states[:, _plant.X.OMEGA]
    energy = 0.5 * p.J * omega**2 + 0.5 * abs(p.stiffness_nm_per_rad) * phi**2
    assert np.all(np.diff(energy) <= 1e-6 * energy[0])
    assert energy[-1] < 1e-3 * energy[0]


# -- pressure control unit (eq. 4) --------------------------------------------------------


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_valve_saturates_at_dp_max(quiet_sim: SimHardware, sign: float) -> None:
    p = quiet_sim.params
    last = run_hw(quiet_sim, sign * 5.0, ticks(12.0 * p.T_C))[-1]
    assert last[S.P1] == pytest.approx(p.p0 - sign * p.dp_max, abs=1e-4)
    assert last[S.P2] == pytest.approx(p.p0 + sign * p.dp_max, abs=1e-4)


def test_nan_command_is_treated_as_zero(sim_factory: Callable[..., SimHardware]) -> None:
    p = quiet_params()
    n = ticks(0.5)
    frames = run_hw(sim_factory(p), math.nan, n)
    np.testing.assert_array_equal(frames[:, S.P1], p.p0)
    np.testing.assert_array_equal(frames[:, S.P2], p.p0)
    np.testing.assert_array_equal(frames[:, S.ANGLE_TRUE], 0.0)
    # After a step, NaN relaxes the muscles exactly as a zero command does.
    nan_sim, zero_sim = sim_factory(p), sim_factory(p)
    run_hw(nan_sim, 1.0, n)
    run_hw(zero_sim, 1.0, n)
    a = run_hw(nan_sim, math.nan, n, t0_s=n * PERIOD_S)
    b = run_hw(zero_sim, 0.0, n, t0_s=n * PERIOD_S)
    np.testing.assert_array_equal(a, b)
    assert a[0, S.P2] - p.p0 > 0.9  # the NaN run did start from a pressurised muscle


@pytest.mark.parametrize("T_C", [DEFAULT.T_C, 0.05])
def test_pressure_time_constant(sim_factory: Callable[..., SimHardware], T_C: float) -> None:
    p = quiet_params(T_C=T_C)
    dp = 1.0
    frames = run_hw(sim_factory(p), dp, ticks(2.0 * T_C))
    rise = dp_actual(frames) / dp
    assert rise[ticks(T_C)] == pytest.approx(1.0 - math.exp(-1.0), rel=0.02)
    # First order all along (eq. 4), for both muscles.
    t = np.arange(frames.shape[0]) * PERIOD_S
    np.testing.assert_allclose(frames[:, S.P2] - p.p0, dp * (1.0 - np.exp(-t / T_C)), atol=1e-9)
    np.testing.assert_allclose(p.p0 - frames[:, S.P1], dp * (1.0 - np.exp(-t / T_C)), atol=1e-9)


# -- joint limits -------------------------------------------------------------------------


def test_angle_limit_from_pretension() -> None:
    # One muscle at zero, the other at maximum contraction: 0.15 l_max / r (section 2).
    assert DEFAULT.angle_limit_rad == pytest.approx(0.15 * DEFAULT.l_max / DEFAULT.r)
    assert DEFAULT.angle_limit_rad == pytest.approx(1.658, abs=5e-4)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_hard_stop(sign: float) -> None:
    # A frictionless, undamped joint launched from rest so fast that it would swing 1.5× past the limit.
    p = quiet_params(C=0.0, D=0.0)
    pp = p.to_array()
    limit = p.angle_limit_rad
    omega0 = sign * 1.5 * limit / p.T_J_s
    n = ticks(0.5)

    def launch(pp_run: Vec) -> Vec:
        x = _plant.new_state(pp_run)
        x[_plant.X.OMEGA] = omega0
        return run_plant(pp_run, 0.0, n, x)

    free = pp.copy()
    free[P.PHIMAX] = 10.0 * limit
    assert np.max(sign * launch(free)[:, _plant.X.PHI]) > 1.2 * limit  # the stop is what holds it

    states = launch(pp)
    phi, omega = states[:, _plant.X.PHI], states[:, _plant.X.OMEGA]
    assert np.max(np.abs(phi)) <= limit
    hit = int(np.argmax(sign * phi >= limit - 1e-3))
    assert sign * phi[hit] >= limit - 1e-3 and hit > 0
    assert sign * omega[hit - 1] > 0.5 * abs(omega0)  # it arrived fast…
    # …and left at the speed the restoring torque gives in one tick: the impact velocity is gone.
    max_return = abs(p.stiffness_nm_per_rad) * limit / p.J * PERIOD_S
    assert sign * omega[hit] <= 0.0
    assert abs(omega[hit]) < max_return


# -- load ---------------------------------------------------------------------------------


def test_load_sets_the_papers_inertia(sim: SimHardware) -> None:
    assert sim.inertia_kgm2 == pytest.approx(sim.params.J)
    sim.attach_load(0.8)
    assert sim.inertia_kgm2 == pytest.approx(0.036, rel=1e-3)  # section 4.1, Fig. 14
    sim.detach_load()
    assert sim.inertia_kgm2 == pytest.approx(sim.params.J)
    for bad in (-0.1, 6.0):
        with pytest.raises(ValueError, match="load_kg"):
            sim.attach_load(bad)


def oscillation_period_s(sim: SimHardware, dp_kgcm2: float) -> float:
    frames = run_hw(sim, dp_kgcm2, ticks(1.5))
    peaks = peak_times(frames[:, S.ANGLE_TRUE], PERIOD_S)
    assert peaks.size >= 3
    return float(np.mean(np.diff(peaks[:3])))


def test_load_slows_the_natural_oscillation(sim_factory: Callable[..., SimHardware]) -> None:
    # A fast PCU (T_C = 5 ms) so the step excites the joint's own oscillation.
    p = quiet_params(T_C=0.005)
    bare = sim_factory(p)
    loaded = sim_factory(p)
    loaded.attach_load(0.8)
    t_bare = oscillation_period_s(bare, 0.1)
    t_loaded = oscillation_period_s(loaded, 0.1)
    # Eq. 8's damped period for the bar alone (ζ = 0.26 shortens nothing much).
    wn, zeta, _ = joint_tf(p).damp()
    assert t_bare == pytest.approx(2.0 * math.pi / (wn[0] * math.sqrt(1.0 - zeta[0] ** 2)), rel=0.02)
    # T ∝ √J (ζ also drops with J, which shortens the loaded damped period by ~3 %).
    assert t_loaded / t_bare == pytest.approx(math.sqrt(0.036 / 0.0085), rel=0.1)


# -- clamp --------------------------------------------------------------------------------


@pytest.mark.parametrize("dp_kgcm2", [-1.5, 0.5, 2.0])
def test_clamped_joint_torque_follows_dp(sim: SimHardware, dp_kgcm2: float) -> None:
    p = sim.params
    sim.clamp(0.0)
    frames = run_hw(sim, dp_kgcm2, ticks(12.0 * p.T_C))
    np.testing.assert_array_equal(frames[:, S.ANGLE_TRUE], 0.0)
    np.testing.assert_array_equal(frames[:, S.ANGLE], 0.0)
    settled = torque_nm(frames[-1000:], p)
    assert np.mean(settled) == pytest.approx(p.torque_gain_nm_per_kgcm2 * dp_kgcm2, rel=5e-3)


def test_clamp_at_an_angle_and_release(sim: SimHardware) -> None:
    p = sim.params
    angle = 0.2
    sim.clamp(angle)
    dp = 1.0
    frames = run_hw(sim, dp, ticks(12.0 * p.T_C))
    np.testing.assert_array_equal(frames[1:, S.ANGLE_TRUE], angle)
    expected = _plant.static_torque(angle, dp, p.to_array())  # eq. 2 at the clamp angle
    assert np.mean(torque_nm(frames[-1000:], p)) == pytest.approx(expected, rel=5e-3)
    assert expected < p.torque_gain_nm_per_kgcm2 * dp  # the muscles' spring works against Δp here
    sim.clamp(None)
    free = run_hw(sim, dp, ticks(1.0), t0_s=sim.time_s)
    # Released, it settles where the static torque balances friction, near K_J Δp.
    assert free[-1, S.ANGLE_TRUE] == pytest.approx(p.K_J * dp, abs=2.0 * p.hysteresis / abs(p.stiffness_nm_per_rad))


# -- update_params ------------------------------------------------------------------------


def test_update_params_keeps_the_state_and_changes_behaviour(sim_factory: Callable[..., SimHardware]) -> None:
    sim = sim_factory(quiet_params())
    dp = 1.0
    before = run_hw(sim, dp, 200)[-1]
    t_before, angle_before = sim.time_s, sim.angle_rad
    new = sim.update_params(T_C=0.05)
    assert new.T_C == 0.05 and sim.params is new
    assert sim.time_s == t_before and sim.angle_rad == angle_before
    after = run_hw(sim, dp, 1, t0_s=t_before)
    np.testing.assert_array_equal(after[0], before)  # nothing reset: same pressures, angle, clock
    # The pressure error now shrinks at the new T_C per tick.
    target = sim.params.p0 + dp
    ratio = (target - after[1, S.P2]) / (target - after[0, S.P2])
    assert ratio == pytest.approx(math.exp(-PERIOD_S / 0.05), rel=1e-9)
    assert ratio != pytest.approx(math.exp(-PERIOD_S / DEFAULT.T_C), rel=1e-3)


def test_update_params_keeps_load_and_clamp(sim: SimHardware) -> None:
    sim.attach_load(0.8)
    sim.clamp(0.1)
    sim.update_params(hysteresis=0.3, T_C=0.1)
    assert sim.inertia_kgm2 == pytest.approx(0.036, rel=1e-3)
    frames = run_hw(sim, 1.0, 200)
    np.testing.assert_array_equal(frames[1:, S.ANGLE_TRUE], 0.1)


@pytest.mark.parametrize(("field", "value"), [("T_C", -0.1), ("hysteresis", -1.0), ("substeps", 2), ("T_c", 0.1)])
def test_update_params_refuses_bad_values(sim_factory: Callable[..., SimHardware], field: str, value: float) -> None:
    sim, twin = sim_factory(), sim_factory()
    old = sim.params
    with pytest.raises(ValidationError, match=field):
        sim.update_params(**{field: value})
    assert sim.params is old
    # Nothing half-applied: the plant runs on exactly as one that was never asked.
    np.testing.assert_array_equal(run_hw(sim, 1.0, 400), run_hw(twin, 1.0, 400))


@pytest.mark.parametrize("dp_max", [2.01, 10.0])
def test_no_model_commands_more_than_the_valves_range(dp_max: float) -> None:
    """dp_max is bounded by the hard ceiling (the paper's ±2 kg/cm²): a model cannot raise the Δp limit."""
    with pytest.raises(ValidationError, match="dp_max"):
        JointParams(dp_max=dp_max)
    assert JointParams(dp_max=DP_LIMIT_KGCM2).dp_max == 2.0


def test_a_drift_moves_the_muscles_b_linearly_over_its_duration_then_holds() -> None:
    """drift_B_pct −20 over 60 s (a warming muscle): the pressure gain B r falls linearly to 0.8 ×
    by 60 s and holds; the stiffness A r² stays; without a drift nothing moves."""
    h = 1e-3
    pp = PlantParams(drift_B_pct=-20.0, drift_s=60.0).to_array()

    def gain(t: float) -> float:
        return (_plant.static_torque(0.0, h, pp, t) - _plant.static_torque(0.0, -h, pp, t)) / (2 * h)

    def stiffness(t: float) -> float:
        return (_plant.static_torque(h, 0.0, pp, t) - _plant.static_torque(-h, 0.0, pp, t)) / (2 * h)

    g0 = gain(0.0)
    assert g0 == pytest.approx(PlantParams().torque_gain_nm_per_kgcm2, rel=1e-3)
    assert [gain(t) / g0 for t in (30.0, 60.0, 600.0)] == pytest.approx([0.9, 0.8, 0.8], rel=1e-6)
    assert stiffness(60.0) == pytest.approx(stiffness(0.0), rel=1e-9)
    still = PlantParams().to_array()
    assert _plant.static_torque(0.1, 0.5, still, 1e4) == _plant.static_torque(0.1, 0.5, still, 0.0)


def test_a_drifting_plant_runs_headless_and_a_bad_drift_is_named() -> None:
    """Δp held at 0.8 kg/cm² on a muscle losing 20 % of B over 2 s: the joint sinks from the
    nominal joint's angle to the drifted one's (K_J ∝ B), and settles there once the drift is over."""
    from app.channels import CH
    from app.experiments.plans import OpenLoopStepPlan
    from app.experiments.runner import simulate_plan

    plan = OpenLoopStepPlan(duration_s=5.0, dp_kgcm2=0.8, step_at_s=0.05)
    plant = PlantParams(drift_B_pct=-20.0, drift_s=2.0, hysteresis=0.0)

    def angle(p: PlantParams) -> np.ndarray:
        return simulate_plan(plan, "off", plant=p).data[:, CH["angle_true_rad"]]

    drifting, start, end = angle(plant), angle(plant.model_copy(update={"drift_B_pct": 0.0})), angle(plant.drifted())
    assert abs(end[-1]) == pytest.approx(0.8 * abs(start[-1]), rel=0.03)  # the static gain follows B
    assert drifting[-1] == pytest.approx(end[-1], abs=1e-3)  # after the drift: the drifted joint
    assert abs(drifting[1000] - start[1000]) < abs(drifting[1000] - end[1000])  # 0.5 s in: nearer the start
    with pytest.raises(ValueError, match="drift_B_pct"):
        PlantParams(drift_B_pct=60.0)
    with pytest.raises(ValueError, match="drift_A_pct, drift_B_pct"):
        PlantParams(drift_A_pct=-50.0, drift_B_pct=50.0).to_array()
