"""Tests of app.analysis.tuning: Ziegler–Nichols and Chien–Hrones–Reswick (section 4.1)."""

from __future__ import annotations

import json

import pytest

from app.analysis import CRITERIA, FORMS, all_rules, chien_hrones_reswick, identify, ziegler_nichols
from app.paper import PAPER
from drivers.params import JointParams

P = JointParams()
K_CRIT, T_CRIT = PAPER.K_crit.value, PAPER.T_crit_s.value  # section 4.1's ultimate gain and period
T_L, T_A, K_J = PAPER.T_L_s.value, PAPER.T_A_s.value, PAPER.K_J.value  # section 3.3's, as the paper's CHR used them


def test_ziegler_nichols_pid_from_the_papers_ultimate_gain() -> None:
    # NOTES item 5: K_I = 0.75 / (0.5 · 0.175) = 8.57, not the printed 14.3.
    g = ziegler_nichols(K_CRIT, T_CRIT)
    assert g.Kp == pytest.approx(PAPER.zn_Kp.value)
    assert g.Ki == pytest.approx(8.571, rel=1e-3)
    assert g.Kd == pytest.approx(0.0164, rel=1e-2)


def test_ziegler_nichols_pi_and_p() -> None:
    pi = ziegler_nichols(K_CRIT, T_CRIT, "PI")
    assert pi.Kp == pytest.approx(0.5625)
    assert pi.Ki == pytest.approx(0.5625 * 1.2 / T_CRIT)
    assert pi.Kd == 0.0
    p_only = ziegler_nichols(K_CRIT, T_CRIT, "P")
    assert (p_only.Kp, p_only.Ki, p_only.Kd) == (pytest.approx(0.625), 0.0, 0.0)


def test_chr_setpoint_0_pid_from_the_papers_t_l_t_a() -> None:
    # NOTES item 5: Kp = 6, Ki = Kp/T_A = 133, Kd = 0.5 Kp T_L = 0.045 (printed 120 and 0.04).
    g = chien_hrones_reswick(T_L, T_A, K_J, "setpoint-0")
    assert g.Kp == pytest.approx(PAPER.chr_Kp.value)
    assert g.Ki == pytest.approx(133.3, rel=1e-3)
    assert g.Kd == pytest.approx(PAPER.chr_Kd.recomputed_value)


@pytest.mark.parametrize(
    ("criterion", "kp_factor", "ti", "td"),
    [
        ("setpoint-0", 0.6, 1.0 * T_A, 0.5 * T_L),
        ("setpoint-20", 0.95, 1.35 * T_A, 0.47 * T_L),
        ("disturbance-0", 0.95, 2.4 * T_L, 0.42 * T_L),
        ("disturbance-20", 1.2, 2.0 * T_L, 0.42 * T_L),
    ],
)
def test_chr_pid_rows(criterion: str, kp_factor: float, ti: float, td: float) -> None:
    g = chien_hrones_reswick(T_L, T_A, K_J, criterion, "PID")  # type: ignore[arg-type]
    kp = kp_factor * T_A / (K_J * T_L)
    assert (g.Kp, g.Ki, g.Kd) == (pytest.approx(kp), pytest.approx(kp / ti), pytest.approx(kp * td))


@pytest.mark.parametrize(
    ("criterion", "p_factor", "pi_factor", "pi_ti"),
    [
        ("setpoint-0", 0.3, 0.35, 1.2 * T_A),
        ("setpoint-20", 0.7, 0.6, 1.0 * T_A),
        ("disturbance-0", 0.3, 0.6, 4.0 * T_L),
        ("disturbance-20", 0.7, 0.7, 2.3 * T_L),
    ],
)
def test_chr_p_and_pi_rows(criterion: str, p_factor: float, pi_factor: float, pi_ti: float) -> None:
    scale = T_A / (K_J * T_L)
    p_only = chien_hrones_reswick(T_L, T_A, K_J, criterion, "P")  # type: ignore[arg-type]
    assert (p_only.Kp, p_only.Ki, p_only.Kd) == (pytest.approx(p_factor * scale), 0.0, 0.0)
    pi = chien_hrones_reswick(T_L, T_A, K_J, criterion, "PI")  # type: ignore[arg-type]
    assert (pi.Kp, pi.Ki, pi.Kd) == (
        pytest.approx(pi_factor * scale),
        pytest.approx(pi_factor * scale / pi_ti),
        0.0,
    )


@pytest.mark.parametrize(
    "call",
    [
        lambda: ziegler_nichols(0.0, T_CRIT),
        lambda: ziegler_nichols(K_CRIT, -1.0),
        lambda: chien_hrones_reswick(0.0, T_A, K_J),
        lambda: chien_hrones_reswick(T_L, T_A, float("nan")),
    ],
)
def test_rules_reject_non_positive_inputs(call: object) -> None:
    with pytest.raises(ValueError):
        call()  # type: ignore[operator]


def test_all_rules_lists_every_rule_and_form() -> None:
    rules = all_rules(P)
    expected = {f"zn-{f.lower()}" for f in FORMS} | {f"chr-{c}-{f.lower()}" for c in CRITERIA for f in FORMS}
    assert set(rules) == expected
    assert {rules[f"zn-{f.lower()}"].source for f in FORMS} == {"ultimate_gain_linear"}
    json.dumps({k: v.model_dump() for k, v in rules.items()})  # plain JSON


def test_all_rules_chr_uses_identify() -> None:
    ident = identify(P)
    entry = all_rules(P)["chr-setpoint-0-pid"]
    expected = chien_hrones_reswick(ident.T_L_s, ident.T_A_s, ident.K_J, "setpoint-0", "PID")
    assert (entry.Kp, entry.Ki, entry.Kd) == (expected.Kp, expected.Ki, expected.Kd)
    assert entry.source == "identify"
    assert entry.inputs == {"T_L": ident.T_L_s, "T_A": ident.T_A_s, "K": ident.K_J}


def test_all_rules_with_the_papers_ultimate_gain() -> None:
    entry = all_rules(P, K_crit=K_CRIT, T_crit=T_CRIT)["zn-pid"]
    assert entry.source == "given"
    assert (entry.Kp, entry.Ki) == (pytest.approx(PAPER.zn_Kp.value), pytest.approx(8.571, rel=1e-3))


def test_all_rules_needs_both_or_neither_ultimate_values() -> None:
    with pytest.raises(ValueError, match="both"):
        all_rules(P, K_crit=K_CRIT)
