"""app.paper: the paper's numbers, checked against each other and against the project's defaults.

NOTES.md lives outside the repository, so its recomputations are checked by recomputing them
here from the printed parameters (eqs. 3–8, the tuning rules, the Hurwitz minors).
"""

from __future__ import annotations

import dataclasses
import math

import pytest

from app.analysis import hurwitz_minors
from app.channels import TICK_HZ
from app.control.gains import PRESETS, resolve
from app.experiments.plans import LoadPlan, SinePlan
from app.paper import PAPER, PaperNumber
from drivers.params import JointParams
from drivers.sim.params import PlantParams

P = PAPER


def test_every_entry_has_a_value_a_unit_field_and_a_source() -> None:
    table = P.table()
    assert len(table) == len(dataclasses.fields(P))
    for name, n in table.items():
        assert isinstance(n, PaperNumber), name
        assert n.source, name
        assert math.isfinite(n.value) and math.isfinite(n.recomputed_value), name


def test_a_number_needs_digits() -> None:
    with pytest.raises(ValueError, match="printed or a recomputed"):
        PaperNumber(None, "s", "nowhere")
    with pytest.raises(ValueError):
        PaperNumber("0,175", "s", "a comma typo")


def test_printed_digits_parse_with_the_papers_minus_sign() -> None:
    assert P.A.printed == "−23450" and P.A.value == -23450.0
    assert P.T_J_s.value == 0.032 and P.T_J_s.recomputed_value == 0.03169
    assert P.B_implied.printed is None and P.B_implied.value == 133.6  # NOTES derives it, the paper does not print it


def test_eqs_6_to_8_recomputed_from_the_printed_parameters() -> None:
    A, B, D, r, J = (P.A.value, P.B.value, P.D.value, P.r_m.value, P.J.value)
    assert A * r**2 == pytest.approx(P.Ar2.recomputed_value, rel=1e-3)
    assert B * r == pytest.approx(P.Br.recomputed_value, rel=1e-3)
    t_j_s = math.sqrt(-J / (A * r**2))
    assert t_j_s == pytest.approx(P.T_J_s.recomputed_value, rel=1e-3)
    assert abs(D / (2 * A * r**2 * t_j_s)) == pytest.approx(P.zeta.recomputed_value, rel=1e-3)
    assert -B / (A * r) == pytest.approx(P.K_J.recomputed_value, rel=1e-3)
    # The paper rounds the same numbers to two digits.
    assert t_j_s == pytest.approx(P.T_J_s.value, rel=0.02)
    assert abs(D / (2 * A * r**2 * t_j_s)) == pytest.approx(P.zeta.value, rel=0.02)


def test_the_b_the_papers_k_j_implies() -> None:
    """NOTES item 2: K_J ≈ 0.3 means B ≈ 133.6, B r ≈ 2.54."""
    B, r, A = P.B_implied.value, P.r_m.value, P.A.value
    assert -B / (A * r) == pytest.approx(P.K_J.value, rel=1e-3)
    assert B * r == pytest.approx(P.Br_implied.value, rel=1e-3)


def test_testbed_ratios() -> None:
    assert 1 - P.pretension_pct.value / 100 == pytest.approx(P.rest_length_ratio.value)
    assert P.inner_rate_khz.value / P.outer_rate_khz.value == pytest.approx(P.rate_ratio.value)
    assert P.T_L_s.recomputed_value / P.T_A_s.recomputed_value == pytest.approx(P.TL_over_TA.recomputed_value, rel=3e-3)


def test_the_tuning_rules_on_the_papers_inputs() -> None:
    """Section 4.1 and NOTES item 5: the printed rule results and their recomputation."""
    zn_kp = 0.6 * P.K_crit.value
    assert zn_kp == pytest.approx(P.zn_Kp.value) == pytest.approx(P.zn_Kp.recomputed_value)
    assert zn_kp / (0.5 * P.T_crit_s.value) == pytest.approx(P.zn_Ki.recomputed_value, rel=1e-3)
    assert 0.12 * zn_kp * P.T_crit_s.value == pytest.approx(P.zn_Kd.value, rel=0.02)
    chr_kp = 0.6 * P.T_A_s.value / (P.K_J.value * P.T_L_s.value)
    assert chr_kp == pytest.approx(P.chr_Kp.value)
    assert chr_kp / P.T_A_s.value == pytest.approx(P.chr_Ki.recomputed_value, rel=3e-3)
    assert 0.5 * chr_kp * P.T_L_s.value == pytest.approx(P.chr_Kd.recomputed_value)


def test_the_hurwitz_numbers_agree_with_each_other() -> None:
    """NOTES item 4: its minors follow from its coefficients, which the paper's matrix rounds; H5 = a5 · H4.

    (That the coefficients follow from eq. 15 with B r = 2.54 is app.analysis' test.)
    """
    a = [n.recomputed_value for n in P.char_poly]
    for coeff, n in zip(a, P.char_poly, strict=True):
        assert coeff == pytest.approx(n.value, rel=0.05)  # the paper's matrix, rounded
    assert P.hurwitz_row4_entry2.recomputed_value == P.a0.value  # the printed 0.015 is a0's typo
    for minor, n in zip(hurwitz_minors(a)[1:], P.hurwitz_minors, strict=True):
        assert minor == pytest.approx(n.recomputed_value, rel=0.01)
    assert P.H5.value == pytest.approx(P.a5.value * P.H4.value, rel=0.02)  # the paper's own H5 = a5 · H4
    # ... yet its H4 does not follow from its own matrix (item 4).
    assert hurwitz_minors([n.value for n in P.char_poly])[3] < 0.5 * P.H4.value


def test_the_joint_defaults_are_the_printed_parameters() -> None:
    """drivers/ cannot import app/, so its defaults are literals: they must be these."""
    p = JointParams()
    assert (p.A, p.B, p.C, p.D, p.r, p.J) == (P.A.value, P.B.value, P.C.value, P.D.value, P.r_m.value, P.J.value)
    assert (p.T_C, p.K_C, p.p0, p.dp_max) == (P.T_C_s.value, P.K_C.value, P.p0_kgcm2.value, P.dp_max_kgcm2.value)
    assert p.l_max * 1e3 == pytest.approx(P.l_max_mm.value)
    assert p.pretension * 100 == pytest.approx(P.pretension_pct.value)
    assert p.max_contraction * 100 == pytest.approx(P.max_contraction_pct.value)


def test_the_simulator_and_the_loop_rates_are_the_testbeds() -> None:
    plant = PlantParams()
    assert plant.encoder_steps == P.encoder_steps.value
    assert plant.inertia_with_load(P.load_mass_kg.value) == pytest.approx(P.J_load.value)
    assert TICK_HZ == P.pid_rate_khz.value * 1e3 == P.inner_rate_khz.value * 1e3
    assert resolve("pi-mbpi-paper")[1].model_dump()["ratio"] == P.rate_ratio.value


def test_the_presets_and_plans_carry_the_papers_gains_and_experiments() -> None:
    assert PRESETS["pid-zn"].gains == {"Kp": 0.4, "Ki": 7.0, "Kd": 0.08}
    assert PRESETS["pid-chr"].gains == {"Kp": 0.2, "Ki": 4.0, "Kd": 0.0014}
    paper = {"Kp_pos": 4.0, "Ki_pos": 8.0, "Kp_tau": 0.1, "Ki_tau": 10.0}
    assert PRESETS["pi-mbpi-paper"].gains == PRESETS["pi-pi-paper"].gains == paper
    assert (SinePlan().amplitude_rad, SinePlan().omega_rad_s, LoadPlan().mass_kg) == (0.15, 2.0, 0.8)


def test_docs_paper_md_is_the_table() -> None:
    """A clone carries the paper's numbers with their sources: docs/paper.md, generated from the table."""
    from pathlib import Path

    from app.paper import markdown

    doc = Path(__file__).resolve().parents[2] / "docs" / "paper.md"
    assert doc.read_text(encoding="utf-8") == markdown(), "regenerate: python -m app.paper > docs/paper.md"
