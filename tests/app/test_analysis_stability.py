"""Tests of app.analysis.stability: the Table 1 cascade, its Hurwitz test and the PID loop."""

from __future__ import annotations

import json

import control as ct
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from app.analysis import (
    cascade_closed_loop,
    cascade_stability,
    hurwitz_matrix,
    hurwitz_minors,
    pcu_tf,
    pid_loop,
    pid_stability,
    ultimate_gain_linear,
)
from app.paper import PAPER
from drivers.params import JointParams

P = JointParams()
PAPER_GAINS = PAPER.cascade_gains
PID_ZN = tuple(PAPER.zn_gains_used.values())
PID_CHR = tuple(PAPER.chr_gains_used.values())


def _variant(**changes: float) -> JointParams:
    return JointParams.model_validate({**P.model_dump(), **changes})


P_PAPER = _variant(B=PAPER.B_implied.value)  # B r ≈ 2.54, the K_J ≈ 0.3 the paper's matrix uses (NOTES item 2)


def _notes_polynomial(p: JointParams, Kp_pos: float, Ki_pos: float, Kp_tau: float, Ki_tau: float) -> list[float]:
    """The consistent eq. 15 of NOTES.md (with K_C folded into B r)."""
    J, T, Ar2 = p.J, p.T_C, p.stiffness_nm_per_rad
    Br = p.K_C * p.torque_gain_nm_per_kgcm2
    return [
        J * T,
        J * (1 + Br * Kp_tau),
        J * Br * Ki_tau - Ar2 * T,
        Br * Kp_tau * Kp_pos - Ar2,
        Br * (Kp_tau * Ki_pos + Ki_tau * Kp_pos),
        Br * Ki_tau * Ki_pos,
    ]


# --- Hurwitz determinants -------------------------------------------------------------------


def test_hurwitz_matrix_has_the_paper_layout() -> None:
    a = [10.0, 11.0, 12.0, 13.0, 14.0, 15.0]  # a0..a5
    expected = [
        [11, 13, 15, 0, 0],
        [10, 12, 14, 0, 0],
        [0, 11, 13, 15, 0],
        [0, 10, 12, 14, 0],
        [0, 0, 11, 13, 15],
    ]
    np.testing.assert_array_equal(hurwitz_matrix(a), expected)


def test_hurwitz_minors_low_degree_closed_forms() -> None:
    assert hurwitz_minors([2.0, 3.0, 5.0]) == pytest.approx([3.0, 15.0])
    a0, a1, a2, a3 = 1.0, 4.0, 6.0, 7.0
    h2 = a1 * a2 - a0 * a3
    assert hurwitz_minors([a0, a1, a2, a3]) == pytest.approx([a1, h2, a3 * h2])
    assert hurwitz_minors([1.0]) == []


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.floats(-3.0, -1e-2), st.floats(1e-2, 3.0)), min_size=2, max_size=6))
def test_hurwitz_criterion_agrees_with_the_roots(roots_re: list[float]) -> None:
    coeffs = np.poly(roots_re)
    hurwitz_stable = bool(np.all(coeffs > 0) and all(h > 0 for h in hurwitz_minors(coeffs)))
    assert hurwitz_stable == (max(roots_re) < 0)


# --- The cascade of Table 1 -----------------------------------------------------------------


def _interconnected(p: JointParams, Kp_pos: float, Ki_pos: float, Kp_tau: float, Ki_tau: float,
                    Kd_pos: float = 0.0) -> ct.StateSpace:  # fmt: skip
    """The oracle: the same cascade assembled by python-control from its blocks (eqs. 3–5, 10–11)."""
    position = ct.ss([[0.0]], [[1.0, 0.0]], [[Ki_pos]], [[Kp_pos, -Kd_pos]], inputs=["e_phi", "phi_dot"],
                     outputs="tau_ref", name="position_pi")  # fmt: skip
    torque = ct.ss([[0.0]], [[1.0]], [[Ki_tau]], [[Kp_tau]], inputs="e_tau", outputs="u", name="torque_pi")
    pcu = ct.ss(pcu_tf(p), inputs="u", outputs="dp", name="pcu")
    Ar2, Br = p.stiffness_nm_per_rad, p.torque_gain_nm_per_kgcm2
    joint = ct.ss([[0.0, 1.0], [Ar2 / p.J, 0.0]], [[0.0], [Br / p.J]], [[1.0, 0.0], [Ar2, 0.0], [0.0, 1.0]],
                  [[0.0], [Br], [0.0]], inputs="dp", outputs=["phi", "tau_a", "phi_dot"], name="joint")  # fmt: skip
    return ct.interconnect(
        [position, torque, pcu, joint],
        connections=[["position_pi.e_phi", "-joint.phi"], ["position_pi.phi_dot", "joint.phi_dot"],
                     ["torque_pi.e_tau", "position_pi.tau_ref", "-joint.tau_a"], ["pcu.u", "torque_pi.u"],
                     ["joint.dp", "pcu.dp"]],
        inplist=["position_pi.e_phi"], outlist=["joint.phi", "joint.tau_a", "pcu.dp"],
    )  # fmt: skip


@settings(max_examples=25, deadline=None)
@given(
    st.floats(0.005, 0.2), st.floats(0.02, 0.5), st.floats(0.5, 2.0), st.floats(-40.0, -0.5),
    st.floats(0.0, 30.0), st.floats(0.0, 200.0), st.floats(0.0, 3.0), st.floats(0.0, 50.0), st.floats(0.0, 1.0),
)  # fmt: skip
def test_the_cascades_assembly_agrees_with_python_controls_interconnect(
    J: float, T_C: float, K_C: float, A_scale: float, Kp_pos: float, Ki_pos: float, Kp_tau: float, Ki_tau: float,
    Kd_pos: float,
) -> None:  # fmt: skip
    """Same poles and the same transfer from φ_ref to φ, τ_a and Δp, over plants and gains."""
    p = _variant(J=J, T_C=T_C, K_C=K_C, A=P.A * -A_scale / 20.0)
    ours = cascade_closed_loop(p, Kp_pos, Ki_pos, Kp_tau, Ki_tau, Kd_pos)
    oracle = _interconnected(p, Kp_pos, Ki_pos, Kp_tau, Ki_tau, Kd_pos)
    np.testing.assert_allclose(np.poly(np.linalg.eigvals(ours.A)), np.poly(np.linalg.eigvals(oracle.A)),
                               rtol=1e-7, atol=1e-7 * np.abs(np.poly(np.linalg.eigvals(oracle.A))).max())  # fmt: skip
    for s in (0.3j, 2.0 + 1.0j, 17.0j):
        np.testing.assert_allclose(ours(s), oracle(s), rtol=1e-7, atol=1e-9)


def test_cascade_has_five_states_and_tracks_steps() -> None:
    loop = cascade_closed_loop(P, **PAPER_GAINS)
    assert loop.nstates == 5
    assert loop.ninputs == 1
    assert loop.output_labels == ["phi", "tau_a", "dp"]
    # The outer integrator makes φ follow a constant φ_ref exactly.
    assert loop.dcgain()[0] == pytest.approx(1.0)


def test_cascade_matches_the_papers_matrix_and_minors() -> None:
    # NOTES item 4: with B r = 2.54 the coefficients and H2, H3 match the paper (within 2 %).
    result = cascade_stability(P_PAPER, **PAPER_GAINS)
    np.testing.assert_allclose(result.char_poly, [a.recomputed_value for a in PAPER.char_poly], rtol=0.02)
    h1, h2, h3, h4, h5 = result.hurwitz_minors
    assert h1 == pytest.approx(result.char_poly[1])
    assert h2 == pytest.approx(PAPER.H2.recomputed_value, rel=0.02)
    assert h3 == pytest.approx(PAPER.H3.recomputed_value, rel=0.02)
    # The paper's H4 = 5.4 and H5 = 1100 do not follow from its matrix; NOTES recomputes these.
    assert h4 == pytest.approx(PAPER.H4.recomputed_value, rel=0.02)
    assert h5 == pytest.approx(PAPER.H5.recomputed_value, rel=0.02)
    assert h5 == pytest.approx(result.char_poly[5] * h4, rel=1e-9)
    assert result.stable


def test_a0_is_j_times_t_c() -> None:
    p = _variant(J=0.02, T_C=0.08, K_C=1.4)
    assert cascade_stability(p, **PAPER_GAINS).char_poly[0] == pytest.approx(0.02 * 0.08)


def test_load_raises_every_minor() -> None:
    # Section 4, stability: J = 0.036 kg·m² "even stabilizes the system more".
    base = cascade_stability(P_PAPER, **PAPER_GAINS).hurwitz_minors
    loaded = cascade_stability(_variant(B=PAPER.B_implied.value, J=PAPER.J_load.value), **PAPER_GAINS).hurwitz_minors
    assert all(h_load > h for h_load, h in zip(loaded, base, strict=True))


def test_default_b_leaves_a_barely_damped_pair() -> None:
    result = cascade_stability(P, **PAPER_GAINS)
    assert result.stable
    assert result.damping_min == pytest.approx(0.03, abs=0.005)
    least = min(result.poles, key=lambda z: -z[0] / np.hypot(*z))
    assert least[1] != 0.0  # a complex pair, near the joint's 1/T_J ≈ 32 rad/s
    assert abs(least[1]) == pytest.approx(1.0 / P.T_J_s, rel=0.1)


def test_a_high_position_gain_over_a_weak_torque_loop_is_unstable() -> None:
    # Every coefficient is positive, so only the minors reveal it.
    result = cascade_stability(P, Kp_pos=100.0, Ki_pos=8.0, Kp_tau=0.01, Ki_tau=10.0)
    assert all(a > 0 for a in result.char_poly)
    assert min(result.hurwitz_minors) < 0
    assert not result.stable
    assert max(re for re, _ in result.poles) > 0
    assert result.damping_min < 0


def test_a_negative_torque_gain_is_unstable() -> None:
    # 1 + B r Kp_tau < 0 makes a1 negative.
    result = cascade_stability(P, Kp_pos=4.0, Ki_pos=8.0, Kp_tau=-1.0, Ki_tau=10.0)
    assert result.char_poly[1] < 0
    assert not result.stable
    assert max(re for re, _ in result.poles) > 0


_gain = st.floats(0.0, 50.0)


@settings(max_examples=150, deadline=None)
@given(
    Kp_pos=_gain,
    Ki_pos=_gain,
    Kp_tau=st.floats(0.0, 2.0),
    Ki_tau=_gain,
    J=st.floats(0.002, 0.1),
    T_C=st.floats(0.01, 0.5),
    B=st.floats(50.0, 300.0),
    K_C=st.floats(0.5, 2.0),
)
def test_char_poly_matches_the_notes_polynomial(
    Kp_pos: float, Ki_pos: float, Kp_tau: float, Ki_tau: float, J: float, T_C: float, B: float, K_C: float
) -> None:
    p = _variant(J=J, T_C=T_C, B=B, K_C=K_C)
    result = cascade_stability(p, Kp_pos, Ki_pos, Kp_tau, Ki_tau)
    expected = _notes_polynomial(p, Kp_pos, Ki_pos, Kp_tau, Ki_tau)
    scale = max(abs(c) for c in expected)
    np.testing.assert_allclose(result.char_poly, expected, rtol=1e-6, atol=1e-9 * scale)


@settings(max_examples=150, deadline=None)
@given(
    Kp_pos=st.floats(-5.0, 200.0),
    Ki_pos=st.floats(-5.0, 200.0),
    Kp_tau=st.floats(-1.0, 2.0),
    Ki_tau=st.floats(-5.0, 100.0),
    J=st.floats(0.002, 0.1),
)
def test_hurwitz_verdict_agrees_with_the_poles(
    Kp_pos: float, Ki_pos: float, Kp_tau: float, Ki_tau: float, J: float
) -> None:
    result = cascade_stability(_variant(J=J), Kp_pos, Ki_pos, Kp_tau, Ki_tau)
    max_re = max(re for re, _ in result.poles)
    assume(abs(max_re) > 1e-3)  # away from the stability boundary, where rounding decides
    assert result.stable == (max_re < 0)


def test_cascade_stability_serialises_poles_as_pairs() -> None:
    data = json.loads(cascade_stability(P, **PAPER_GAINS).model_dump_json())
    assert len(data["char_poly"]) == 6
    assert len(data["hurwitz_minors"]) == 5
    assert len(data["poles"]) == 5
    assert all(isinstance(z, list) and len(z) == 2 for z in data["poles"])


# --- The PID loop ---------------------------------------------------------------------------


@pytest.mark.parametrize("gains", [PID_ZN, PID_CHR], ids=["pid-zn", "pid-chr"])
def test_papers_pid_gains_are_stable_with_positive_margins(gains: tuple[float, float, float]) -> None:
    result = pid_stability(P, *gains)
    assert result.stable
    assert all(re < 0 for re, _ in result.poles)
    assert result.gain_margin is not None and result.gain_margin > 1.0
    assert result.gain_margin_db == pytest.approx(20 * np.log10(result.gain_margin))
    assert result.phase_margin_deg is not None and result.phase_margin_deg > 0.0
    assert result.crossover_rad_s is not None and result.crossover_rad_s > 0.0
    least = min(-re / np.hypot(re, im) for re, im in result.poles)  # ζ of the least damped pole
    assert result.damping_min == pytest.approx(least) and 0.0 < result.damping_min < 1.0


def test_pid_loop_has_unit_dc_gain() -> None:
    assert pid_loop(P, *PID_ZN).dcgain() == pytest.approx(1.0)


def test_p_only_far_above_the_ultimate_gain_is_unstable() -> None:
    K_crit = ultimate_gain_linear(P).K_crit
    result = pid_stability(P, 3.0 * K_crit, 0.0, 0.0)
    assert not result.stable
    assert max(re for re, _ in result.poles) > 0
    assert result.gain_margin is not None and result.gain_margin < 1.0


def test_ultimate_gain_is_the_stability_boundary() -> None:
    ultimate = ultimate_gain_linear(P)
    assert pid_stability(P, 0.95 * ultimate.K_crit, 0.0, 0.0).stable
    assert not pid_stability(P, 1.05 * ultimate.K_crit, 0.0, 0.0).stable
    poles = pid_loop(P, ultimate.K_crit, 0.0, 0.0).poles()
    critical = poles[np.argmax(poles.real)]
    assert critical.real == pytest.approx(0.0, abs=1e-6)
    assert abs(critical.imag) == pytest.approx(ultimate.omega_crit_rad_s, rel=1e-6)
    assert ultimate.T_crit_s == pytest.approx(2 * np.pi / ultimate.omega_crit_rad_s)


def test_p_only_loop_without_phase_crossover_reports_null_margins() -> None:
    result = pid_stability(P, 0.1, 0.0, 0.0)
    assert result.stable
    assert result.phase_margin_deg is None  # |L| < 1 everywhere: no gain crossover
    data = json.loads(result.model_dump_json())
    assert data["phase_margin_deg"] is None


def test_pid_tf_rejects_a_non_positive_filter_time() -> None:
    with pytest.raises(ValueError):
        pid_stability(P, *PID_ZN, Tf_s=0.0)
