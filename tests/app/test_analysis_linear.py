"""Tests of app.analysis.linear: eqs. 4 and 8, the Fig. 9 step response and section 3.3's T_L, T_A."""

from __future__ import annotations

import json
import math

import control as ct
import numpy as np
import pytest

from app.analysis import (
    controllability_class,
    identify,
    inflection_tangent,
    joint_step_response,
    joint_tf,
    pcu_tf,
)
from app.paper import PAPER
from drivers.params import JointParams

P = JointParams()


def _variant(**changes: float) -> JointParams:
    return JointParams.model_validate({**P.model_dump(), **changes})


def test_pcu_is_a_first_order_lag_with_gain_k_c() -> None:
    p = _variant(K_C=1.3, T_C=0.12)
    tf = pcu_tf(p)
    assert tf.dcgain() == pytest.approx(1.3)
    np.testing.assert_allclose(tf.poles(), [-1.0 / 0.12])


def test_joint_tf_equals_the_physical_form() -> None:
    # Eq. 8 with the positive damping equals B r / (J s² + D s − A r²) (NOTES item 1).
    physical = ct.tf([P.torque_gain_nm_per_kgcm2], [P.J, P.D, -P.stiffness_nm_per_rad])
    omega = np.logspace(-1, 3, 25)
    np.testing.assert_allclose(joint_tf(P)(1j * omega), physical(1j * omega), rtol=1e-12)


def test_joint_tf_gain_and_damping() -> None:
    tf = joint_tf(P)
    assert tf.dcgain() == pytest.approx(P.K_J)
    wn, zeta, _ = tf.damp()
    np.testing.assert_allclose(wn, 1.0 / P.T_J_s)
    np.testing.assert_allclose(zeta, P.zeta)
    assert P.zeta > 0.0


def test_step_response_shape_and_overshoot() -> None:
    r = joint_step_response(P, dp_kgcm2=2.0, t_end_s=0.3, n=3001)
    assert len(r.time_s) == len(r.angle_rad) == 3001
    assert r.time_s[0] == 0.0
    assert r.time_s[-1] == pytest.approx(0.3)
    assert r.angle_rad[0] == pytest.approx(0.0, abs=1e-12)
    assert r.final_angle_rad == pytest.approx(2.0 * P.K_J)
    # Second-order peak overshoot exp(−πζ/√(1−ζ²)).
    overshoot = math.exp(-math.pi * P.zeta / math.sqrt(1.0 - P.zeta**2))
    assert max(r.angle_rad) == pytest.approx(r.final_angle_rad * (1.0 + overshoot), rel=1e-3)


def test_step_response_serialises_to_plain_json() -> None:
    r = joint_step_response(P, n=11)
    data = json.loads(r.model_dump_json())
    assert data["dp_kgcm2"] == 2.0
    assert all(isinstance(v, float) for v in data["angle_rad"])


def test_inflection_tangent_of_two_equal_lags_is_exact_at_sub_sample_level() -> None:
    # y = 1 − (1 + t/τ) e^(−t/τ): inflection at τ, slope 1/(e τ), T_L = (3 − e) τ, T_A = e τ.
    tau = 0.037
    t = np.linspace(0.0, 10 * tau, 201)  # τ falls between samples
    y = 1.0 - (1.0 + t / tau) * np.exp(-t / tau)
    tangent = inflection_tangent(t, y, 1.0)
    assert tangent.t_inflection_s == pytest.approx(tau, rel=2e-3)
    assert tangent.T_L_s == pytest.approx((3.0 - math.e) * tau, rel=2e-3)
    assert tangent.T_A_s == pytest.approx(math.e * tau, rel=1e-3)


def test_inflection_tangent_of_a_negative_step_mirrors_the_positive_one() -> None:
    r = joint_step_response(P, dp_kgcm2=1.0, n=1201)
    up = inflection_tangent(r.time_s, r.angle_rad, r.final_angle_rad)
    down = inflection_tangent(r.time_s, [-v for v in r.angle_rad], -r.final_angle_rad)
    assert down.T_L_s == pytest.approx(up.T_L_s)
    assert down.T_A_s == pytest.approx(up.T_A_s)
    assert down.slope_per_s == pytest.approx(-up.slope_per_s)


def test_inflection_tangent_rejects_a_record_without_an_inflection_point() -> None:
    t = np.linspace(0.0, 1.0, 50)
    with pytest.raises(ValueError, match="edge"):
        inflection_tangent(t, t**2, 1.0)
    with pytest.raises(ValueError):
        inflection_tangent(t, t, 0.0)
    with pytest.raises(ValueError):
        inflection_tangent(t[:10], t, 1.0)


def test_identify_matches_the_recomputed_notes_column() -> None:
    # NOTES.md, "Derived numbers, recomputed"; within 2 %.
    ident = identify(P)
    for name in ("T_J_s", "zeta", "K_J", "T_L_s", "T_A_s", "TL_over_TA"):
        notes = getattr(PAPER, name).recomputed_value
        assert getattr(ident, name) == pytest.approx(notes, rel=0.02), name
    assert ident.controllability == "controllable, high effort"


def test_identify_agrees_with_the_fig9_response() -> None:
    r = joint_step_response(P)
    tangent = inflection_tangent(r.time_s, r.angle_rad, r.final_angle_rad)
    ident = identify(P)
    assert ident.T_L_s == pytest.approx(tangent.T_L_s, rel=1e-3)
    assert ident.T_A_s == pytest.approx(tangent.T_A_s, rel=1e-3)


def test_identify_does_not_depend_on_the_step_size() -> None:
    assert identify(P, dp_kgcm2=0.5).T_L_s == pytest.approx(identify(P).T_L_s, rel=1e-9)


def test_identify_undamped_joint_matches_the_closed_form() -> None:
    # y ∝ 1 − cos(t/T_J): steepest at (π/2) T_J, so T_L = (π/2 − 1) T_J and T_A = T_J.
    ident = identify(_variant(D=0.0))
    assert ident.T_L_s == pytest.approx((math.pi / 2 - 1.0) * ident.T_J_s, rel=1e-3)
    assert ident.T_A_s == pytest.approx(ident.T_J_s, rel=1e-3)


def test_identify_with_load_is_harder_to_control() -> None:
    # Experiment c: J = 0.036 kg·m² lowers ζ and raises T_L/T_A.
    loaded = identify(_variant(J=PAPER.J_load.value))
    assert loaded.zeta < identify(P).zeta
    assert loaded.TL_over_TA > identify(P).TL_over_TA


def test_identify_serialises_to_plain_json() -> None:
    data = json.loads(identify(P).model_dump_json())
    assert set(data) == {"T_J_s", "zeta", "K_J", "T_L_s", "T_A_s", "TL_over_TA", "controllability"}


@pytest.mark.parametrize(
    ("ratio", "expected"),
    [
        (0.0, "easy"),
        (0.05, "easy"),
        (0.1, "controllable"),
        (0.2, "controllable"),
        (0.3, "controllable, high effort"),
        (0.36, "controllable, high effort"),  # the paper's own ratio, section 3.3
        (0.8, "controllable, high effort"),
        (0.81, "hardly controllable"),
    ],
)
def test_controllability_class(ratio: float, expected: str) -> None:
    assert controllability_class(ratio) == expected


@pytest.mark.parametrize("ratio", [-0.1, math.nan, math.inf])
def test_controllability_class_rejects_nonsense(ratio: float) -> None:
    with pytest.raises(ValueError):
        controllability_class(ratio)
