"""The simulator's muscles: the Bridgestone law (eq. 1) fitted to eq. 3, and the joint law (eq. 2).

The fit must make the full nonlinear actuator agree with the paper's linear model at rest
(A r², B r), be a physically possible McKibben muscle, and keep eq. 2's structure.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.params import KGCM2_TO_PA, JointParams
from drivers.sim import plant as _plant
from drivers.sim.driver import SimHardware
from drivers.sim.params import BridgestoneFit, PlantParams, fit_bridgestone

P = JointParams()

# Central differences of a torque that is exactly linear in φ (Δp = 0) and in Δp (φ = 0)
# (eq. 2) are exact up to rounding, so any step works; these are small-signal sized.
H_PHI_RAD = 1e-3
H_DP_KGCM2 = 1e-3

# (A, B) pairs the fit must honour: the paper's, the B its own tuning implies (NOTES item 2),
# and stiffer/softer actuators.
VARIANTS = [
    pytest.param(P.A, P.B, id="paper"),
    pytest.param(P.A, 133.6, id="B-from-K_J=0.3"),
    pytest.param(-15000.0, P.B, id="soft"),
    pytest.param(-40000.0, 250.0, id="stiff"),
    pytest.param(-23450.0, 300.0, id="high-B"),
]


def variant(**changes: float) -> JointParams:
    return JointParams.model_validate({**P.model_dump(), **changes})


def plant_vector(p: JointParams) -> np.ndarray:
    """The compiled plant's parameter vector for a joint (default simulator extras)."""
    return PlantParams.model_validate(p.model_dump()).to_array()


def eq1_force_n(fit: BridgestoneFit, p_kgcm2: float, eps: float) -> float:
    """Eq. 1 as printed, written independently of the plant: F = D0² p [a (1 − ε)² − b]."""
    return fit.D0_m**2 * p_kgcm2 * KGCM2_TO_PA * (fit.a * (1.0 - eps) ** 2 - fit.b)


def eq1_torque_nm(p: JointParams, fit: BridgestoneFit, phi: float, dp: float) -> float:
    """τ = (F₂ − F₁) r with l₁,₂ = l₀ ± rφ, p₁,₂ = p0 ∓ Δp (both muscles pulling)."""
    x = p.r * phi / p.l_max
    f1 = eq1_force_n(fit, p.p0 - dp, p.pretension - x)
    f2 = eq1_force_n(fit, p.p0 + dp, p.pretension + x)
    return (f2 - f1) * p.r


def test_fit_is_a_plausible_mckibben_muscle() -> None:
    fit = fit_bridgestone(P)
    assert fit.D0_m > 0.0 and fit.a > 0.0 and fit.b > 0.0, fit
    assert 20.0 < fit.braid_angle_deg < 55.0, fit
    # a and b are the McKibben coefficients of the same braid angle (Chou & Hannaford).
    theta = math.radians(fit.braid_angle_deg)
    assert fit.a == pytest.approx(3.0 * math.pi / (4.0 * math.tan(theta) ** 2), rel=1e-12)
    assert fit.b == pytest.approx(math.pi / (4.0 * math.sin(theta) ** 2), rel=1e-12)
    # At rest the muscles pull (a pre-tensioned muscle is stretched beyond its zero-force length),
    # and they stop pulling before the maximum contraction.
    assert P.pretension < fit.zero_force_contraction < P.max_contraction, fit


@pytest.mark.parametrize(("A", "B"), VARIANTS)
def test_linearised_static_torque_is_eq3(A: float, B: float) -> None:
    p = variant(A=A, B=B)
    fit = fit_bridgestone(p)
    pp = plant_vector(p)
    k_phi = (_plant.static_torque(H_PHI_RAD, 0.0, pp) - _plant.static_torque(-H_PHI_RAD, 0.0, pp)) / (2.0 * H_PHI_RAD)
    k_dp = (_plant.static_torque(0.0, H_DP_KGCM2, pp) - _plant.static_torque(0.0, -H_DP_KGCM2, pp)) / (2.0 * H_DP_KGCM2)
    shown = f"fit {fit}: ∂τ/∂φ = {k_phi:.6g} N·m/rad, ∂τ/∂Δp = {k_dp:.6g} N·m per kg/cm²"
    assert k_phi == pytest.approx(p.stiffness_nm_per_rad, rel=1e-3), shown
    assert k_dp == pytest.approx(p.torque_gain_nm_per_kgcm2, rel=1e-3), shown
    assert 20.0 < fit.braid_angle_deg < 55.0, shown


@pytest.mark.parametrize(("A", "B"), VARIANTS)
def test_compiled_plant_implements_eq1_with_the_fit(A: float, B: float) -> None:
    p = variant(A=A, B=B)
    fit = fit_bridgestone(p)
    pp = plant_vector(p)
    for phi in (-0.6, -0.1, 0.0, 0.25, 0.8):
        for dp in (-1.5, 0.0, 0.7):
            assert _plant.static_torque(phi, dp, pp) == pytest.approx(
                eq1_torque_nm(p, fit, phi, dp), rel=1e-10, abs=1e-12
            )


def test_braid_angle_bound_is_where_the_fit_stops() -> None:
    # From the two slopes in fit_bridgestone: b = 0 at B_max = −A l_max (1 − ε₀) / (2 p0), and a
    # real braid angle needs b/a > 1/3, i.e. B < B_max (1 − 1/(3 (1 − ε₀)²)).
    u = 1.0 - P.pretension
    b_max = -P.A * P.l_max * u / (2.0 * P.p0)
    b_braid = b_max * (1.0 - 1.0 / (3.0 * u**2))
    assert fit_bridgestone(variant(B=0.99 * b_braid)).braid_angle_deg < 10.0  # a flat braid, but real
    with pytest.raises(ValueError, match=r"^A, B:"):
        fit_bridgestone(variant(B=1.01 * b_braid))
    with pytest.raises(ValueError, match=r"^A, B:"):
        fit_bridgestone(variant(B=0.5 * (b_braid + b_max)))
    with pytest.raises(ValueError, match=r"^B:"):
        fit_bridgestone(variant(B=1.01 * b_max))


def test_impossible_pair_refuses_to_build_a_simulator() -> None:
    # B far beyond what the stiffness allows (5× the paper's B, A as printed): the fitted muscle
    # would need b < 0. The simulator checks the fit when it is built, not mid-run.
    bad = PlantParams(B=5.0 * P.B)
    with pytest.raises(ValueError, match=r"^B:"):
        bad.to_array()
    with pytest.raises(ValueError, match=r"^B:"):
        SimHardware(bad)


def test_torque_at_rest_pressure_is_exactly_linear_in_angle() -> None:
    # Eq. 2 at Δp = 0 is b' r² φ: the two muscles' quadratic terms cancel, while both pull.
    fit = fit_bridgestone(P)
    pp = plant_vector(P)
    phi_slack = (fit.zero_force_contraction - P.pretension) * P.l_max / P.r
    phis = np.linspace(-phi_slack, phi_slack, 101)
    phis = phis[phis != 0.0][1:-1]
    per_rad = np.array([_plant.static_torque(phi, 0.0, pp) / phi for phi in phis])
    np.testing.assert_allclose(per_rad, P.stiffness_nm_per_rad, rtol=1e-9)
    # Beyond that the shortened muscle goes slack (inside the joint range), and the restoring
    # torque falls short of the linear law.
    assert phi_slack < P.angle_limit_rad
    at_limit = _plant.static_torque(P.angle_limit_rad, 0.0, pp)
    assert abs(at_limit) < 0.95 * abs(P.stiffness_nm_per_rad * P.angle_limit_rad)


def test_torque_has_eq2s_phi_squared_dp_term() -> None:
    fit = fit_bridgestone(P)
    pp = plant_vector(P)

    def mixed(phi: float, dp: float) -> float:
        """τ minus its φ-only and Δp-only parts: eq. 2's a' Δp r³ φ²."""
        tau = _plant.static_torque
        return tau(phi, dp, pp) - tau(phi, 0.0, pp) - tau(0.0, dp, pp) + tau(0.0, 0.0, pp)

    phi, dp = 0.4, 1.0
    m = mixed(phi, dp)
    # a' r³ from eq. 1: τ = … + 2 a D0² (r/l_max)² r Δp φ² (the cross term of the two squares).
    a_r3 = 2.0 * fit.a * fit.D0_m**2 * KGCM2_TO_PA * (P.r / P.l_max) ** 2 * P.r
    assert m == pytest.approx(a_r3 * dp * phi**2, rel=1e-6)
    assert m > 1e-3 * abs(P.torque_gain_nm_per_kgcm2 * dp)  # the nonlinearity exists
    assert mixed(2.0 * phi, dp) == pytest.approx(4.0 * m, rel=1e-6)  # ∝ φ²
    assert mixed(-phi, dp) == pytest.approx(m, rel=1e-6)
    assert mixed(phi, 2.0 * dp) == pytest.approx(2.0 * m, rel=1e-6)  # ∝ Δp
    assert mixed(phi, -dp) == pytest.approx(-m, rel=1e-6)
    # At φ = 0 the pressure term is exactly B r Δp (no Δp² term).
    for d in (-2.0, 0.5, 1.7):
        assert _plant.static_torque(0.0, d, pp) == pytest.approx(P.torque_gain_nm_per_kgcm2 * d, rel=1e-12)
    # Section 3.1: disregarding the term is fair in the usual range (the 0.15 rad sine, |Δp| ≤ 2).
    usual = 0.3
    assert abs(mixed(usual, P.dp_max)) < 0.01 * P.torque_gain_nm_per_kgcm2 * P.dp_max


def test_antagonistic_symmetry() -> None:
    pp = plant_vector(P)
    for phi, dp in ((0.3, 0.8), (-1.0, 1.9), (1.5, -0.4)):
        assert _plant.static_torque(-phi, -dp, pp) == pytest.approx(-_plant.static_torque(phi, dp, pp))


def test_muscles_never_push_over_the_joint_range() -> None:
    p = PlantParams()
    fit = fit_bridgestone(p)
    pp = p.to_array()
    phis = np.linspace(-p.angle_limit_rad, p.angle_limit_rad, 121)
    pressures = np.linspace(p.p_min, p.p_max, 13)
    raw_min = math.inf
    for phi in phis:
        x = p.r * phi / p.l_max
        for p1 in pressures:
            for p2 in pressures:
                f1, f2 = _plant.muscle_forces(phi, p1, p2, pp)
                assert f1 >= 0.0 and f2 >= 0.0, (phi, p1, p2, f1, f2)
                raw_min = min(raw_min, eq1_force_n(fit, p2, p.pretension + x))
    # Eq. 1 alone would push near the limit (ε beyond the zero-force contraction): the clip matters.
    assert raw_min < 0.0
    f1, f2 = _plant.muscle_forces(p.angle_limit_rad, p.p0, p.p0, pp)
    assert f2 == 0.0 and f1 > 0.0  # the shortened muscle is slack, the stretched one pulls
