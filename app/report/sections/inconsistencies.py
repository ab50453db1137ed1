"""Section "The paper's inconsistencies that matter": NOTES.md's items 1–6, each with today's numbers."""

from __future__ import annotations

from app.paper import PAPER
from app.report._markdown import num
from app.report.derived import GRID_J, Analysis, cascade_gains


def section_inconsistencies(a: Analysis) -> str:
    p, pi, P = a.p, a.p_implied, PAPER
    b_implied = num(P.B_implied.value, 4)
    hz = a.hurwitz[(P.B_implied.value, GRID_J[0])]
    g = cascade_gains("pi-mbpi-paper")
    br = pi.torque_gain_nm_per_kgcm2
    printed_s1 = br * g["Kp_pos"] * g["Ki_tau"] + g["Ki_pos"] * g["Kp_pos"]
    consistent_s1 = br * (g["Kp_tau"] * g["Ki_pos"] + g["Ki_tau"] * g["Kp_pos"])
    zeta_printed = p.D / (2.0 * p.stiffness_nm_per_rad * p.T_J_s)
    items = [
        f"1. **Sign of damping.** Eq. 6/7 as printed give ζ = D / (2 A r² T_J) = {num(zeta_printed)} (A < 0); "
        f"the C, D terms oppose motion, so the model uses |ζ| = {num(a.ident.zeta)}.",
        f"2. **K_J.** −B/(A r) with the printed numbers is {num(a.ident.K_J)}, not {P.K_J.printed}; the paper's "
        f"CHR gains and Hurwitz matrix fit B = {b_implied} (K_J = {num(a.ident_implied.K_J)}, "
        f"B r = {num(br)} N·m per kg/cm²). The simulator and controllers use the printed B.",
        f"3. **Eqs. 14–15.** Eq. 14 has K_Iτ where K_Ip belongs, and eq. 15's s¹ coefficient "
        f"(B r K_Pp K_Iτ + K_Ip K_Pp = {num(printed_s1, 4)} with B = {b_implied}) should be "
        f"B r (K_Pτ K_Ip + K_Iτ K_Pp) = {num(consistent_s1, 4)}; "
        f"the polynomial assembled from the blocks has a4 = {num(hz.char_poly[4], 4)}.",
        f"4. **Hurwitz minors.** H2, H3 match ({num(hz.hurwitz_minors[1])}, {num(hz.hurwitz_minors[2])}); "
        f"H4 = {P.H4.printed} and H5 = {P.H5.printed} do not ({num(hz.hurwitz_minors[3])}, "
        f"{num(hz.hurwitz_minors[4])}). The verdict (all positive, stable) stands either way.",
        f"5. **Tuning arithmetic.** ZN: K_I = K_P/(0.5 T_crit) = {num(a.zn_paper_inputs.Ki)}, not "
        f"{P.zn_Ki.printed}; CHR: K_I = {num(a.chr_paper_inputs.Ki)} (printed {P.chr_Ki.printed}), "
        f"K_D = {num(a.chr_paper_inputs.Kd)} (printed {P.chr_Kd.printed}). The detuned ZN set raises K_D fivefold "
        f"({P.zn_Kd.printed} → {P.zn_Kd_used.printed}) while K_P falls, which no rule explains.",
        f"6. **Units.** The gains' units are not stated. In rad and kg/cm² the linear plant's K_crit is "
        f"{num(a.ultimate.K_crit)}, the simulator's {num(a.critical_frictionless.K_crit)} without friction: "
        f"far from the paper's {P.K_crit.printed}, so the paper's PID gains (which this project uses as they are) "
        "are probably not in these units; they give slow, lagging tracking here, as in the paper.",
    ]
    return "## The paper's inconsistencies that matter\n\n" + "\n".join(items)
