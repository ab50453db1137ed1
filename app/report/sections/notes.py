"""Section "The paper's numbers": every number of NOTES.md, as printed, as recomputed, and softarm's.

The paper and NOTES columns come from app.paper.PAPER; the softarm column from the analysis,
the presets, the parameters and the run metrics.
"""

from __future__ import annotations

from app.control.gains import PRESETS, RETUNED_CASCADE, resolve
from app.experiments.plans import LoadPlan, SinePlan
from app.experiments.runner import TICK_HZ
from app.paper import PAPER, PaperNumber
from app.report._markdown import NONE, deg, num, pct, printed, recomputed, table, value_range, yes_no
from app.report.derived import GRID_J, Analysis, cascade_gains
from app.report.runs import Runs

HEADER = ["quantity", "paper", "NOTES recomputed", "softarm (now)", "note"]


def _paper_row(label: str, n: PaperNumber, softarm: str, note: str = "") -> list[str]:
    return [label, printed(n), recomputed(n), softarm, note]


def _pair(values: dict[float, float | None], digits: int = 3) -> str:
    """'B = 133.6: x; B = 174.2: y'."""
    return "; ".join(f"B = {num(b, 4)}: {num(v, digits)}" for b, v in values.items())


def _heading(title: str) -> list[str]:
    return [f"**{title}**", "", "", "", ""]


def _testbed_rows(a: Analysis) -> list[list[str]]:
    p, pl, P = a.p, a.plant, PAPER
    ratio = int(resolve("pi-mbpi")[1].model_dump()["ratio"])
    return [
        _heading("Testbed"),
        _paper_row(
            "muscle length l_max (mm)", P.l_max_mm, num(p.l_max * 1e3), f"Shadow {P.l_max_mm.printed} mm muscles"
        ),
        _paper_row("max contraction (%)", P.max_contraction_pct, pct(p.max_contraction)),
        _paper_row("pre-tension (%)", P.pretension_pct, pct(p.pretension)),
        _paper_row("rest length l_0 / l_max", P.rest_length_ratio, num(1.0 - p.pretension)),
        _paper_row(
            "chain wheel radius r (m)",
            P.r_m,
            num(p.r),
            f"the paper says 'diameter is r = {P.r_m.printed} m'; used as radius",
        ),
        [
            "joint limit (rad)",
            NONE,
            NONE,
            num(p.angle_limit_rad),
            f"softarm: where one muscle hits 0 % or {P.max_contraction_pct.printed} % contraction",
        ],
        _paper_row("co-contraction pressure p0 (kg/cm²)", P.p0_kgcm2, num(p.p0)),
        ["Δp range (kg/cm²)", f"±{P.dp_max_kgcm2.printed}", NONE, f"±{num(p.dp_max)}", ""],
        _paper_row(
            "encoder (steps/turn)",
            P.encoder_steps,
            str(pl.encoder_steps),
            f"resolution {num(360.0 / pl.encoder_steps)}°",
        ),
        _paper_row("PID rate (kHz)", P.pid_rate_khz, num(TICK_HZ / 1e3)),
        [
            "inner / outer loop rate (kHz)",
            f"{P.inner_rate_khz.printed} / {P.outer_rate_khz.printed} (1:{recomputed(P.rate_ratio)})",
            NONE,
            f"{num(TICK_HZ / 1e3)} / {num(TICK_HZ / ratio / 1e3)}",
            f"ratio {ratio}",
        ],
    ]


def _model_rows(a: Analysis, runs: Runs) -> list[list[str]]:
    p, P = a.p, PAPER
    j_load = float(runs.ch("load", "pi-mbpi")["inertia_kgm2"].max())
    return [
        _heading("Model (section 3)"),
        _paper_row("A (N/m)", P.A, num(p.A, 5)),
        _paper_row("B (N·cm²/kg)", P.B, num(p.B, 4)),
        _paper_row("C (N·m·s)", P.C, num(p.C)),
        _paper_row("D (N·m·s)", P.D, num(p.D)),
        _paper_row("A r² (N·m/rad)", P.Ar2, num(p.stiffness_nm_per_rad, 4)),
        _paper_row("B r (N·m per kg/cm²)", P.Br, num(p.torque_gain_nm_per_kgcm2, 4)),
        _paper_row("K_C", P.K_C, num(p.K_C)),
        _paper_row("T_C (s)", P.T_C_s, num(p.T_C), "worst case (5 m tubes)"),
        _paper_row("J (kg·m²)", P.J, num(p.J), "bar only"),
        _paper_row("load mass (kg)", P.load_mass_kg, num(LoadPlan().mass_kg)),
        _paper_row("J with load (kg·m²)", P.J_load, num(j_load), "softarm: inertia channel of the (c) run"),
    ]


def _derived_rows(a: Analysis, runs: Runs) -> list[list[str]]:
    P, ident = PAPER, a.ident
    ol = runs.met("open-loop-step", "off")
    return [
        _heading("Derived (eqs. 6–8, section 3.3)"),
        _paper_row("T_J (s)", P.T_J_s, num(ident.T_J_s, 4), "identify()"),
        _paper_row("ζ", P.zeta, num(ident.zeta, 4), "magnitude; eq. 6 as printed gives a negative ζ (item 1)"),
        _paper_row(
            "K_J (rad per kg/cm²)",
            P.K_J,
            num(ident.K_J, 3),
            f"with B = {num(P.B_implied.value, 4)}: {num(a.ident_implied.K_J, 3)} (item 2)",
        ),
        [
            "Fig. 9 step Δp (kg/cm²) → final φ (rad)",
            printed(P.step_dp_kgcm2),
            NONE,
            f"{num(P.step_dp_kgcm2.value)} → {num(P.step_dp_kgcm2.value * ident.K_J)}",
            "K_J · Δp",
        ],
        _paper_row(
            "T_L (s)",
            P.T_L_s,
            num(ident.T_L_s),
            f"identify() on eq. 8; simulator open loop (with PCU, friction): {num(ol['T_L_s'])}",
        ),
        _paper_row("T_A (s)", P.T_A_s, num(ident.T_A_s), f"simulator open loop: {num(ol['T_A_s'])}"),
        _paper_row(
            "T_L/T_A",
            P.TL_over_TA,
            num(ident.TL_over_TA),
            f"'{ident.controllability}'; simulator open loop: {num(ol['TL_over_TA'])}",
        ),
        [
            "static gain (rad per kg/cm²), simulator",
            NONE,
            NONE,
            num(ol["K_rad_per_kgcm2"]),
            "open-loop step's final angle / Δp, vs K_J",
        ],
    ]


def _pid_rows(a: Analysis, runs: Runs) -> list[list[str]]:
    P = PAPER
    crit = runs.met("critical-gain", "p-only")
    cz = crit["zn_gains"]
    zn = PRESETS["pid-zn"].gains
    chr_ = PRESETS["pid-chr"].gains
    b_implied = num(P.B_implied.value, 4)
    return [
        _heading("PID tuning (section 4.1)"),
        _paper_row(
            "K_crit ((kg/cm²)/rad)",
            P.K_crit,
            num(crit["K_crit"]),
            f"simulator (find_critical_gain, with friction); linear model ultimate_gain_linear(): "
            f"{num(a.ultimate.K_crit)} (B = {b_implied}: {num(a.ultimate_implied.K_crit)}); "
            f"simulator without friction: {num(a.critical_frictionless.K_crit)}",
        ),
        _paper_row(
            "T_crit (s)",
            P.T_crit_s,
            num(crit["T_crit_s"]),
            f"linear: {num(a.ultimate.T_crit_s)}; without friction: {num(a.critical_frictionless.T_crit_s)}",
        ),
        _paper_row(
            "ZN K_P = 0.6 K_crit",
            P.zn_Kp,
            num(a.zn_paper_inputs.Kp),
            f"ziegler_nichols({P.K_crit.printed}, {P.T_crit_s.printed}); from the simulator's K_crit: "
            f"{num(cz['Kp'])}; from the linear model's: {num(a.zn_linear.Kp)}",
        ),
        _paper_row(
            "ZN K_I = K_P / (0.5 T_crit)",
            P.zn_Ki,
            num(a.zn_paper_inputs.Ki),
            f"from the simulator's K_crit: {num(cz['Ki'])}; linear: {num(a.zn_linear.Ki)} (item 5)",
        ),
        _paper_row(
            "ZN K_D = 0.12 K_P T_crit",
            P.zn_Kd,
            num(a.zn_paper_inputs.Kd),
            f"softarm uses the classic 0.125; from the simulator's K_crit: {num(cz['Kd'])}; "
            f"linear: {num(a.zn_linear.Kd)}",
        ),
        [
            "ZN gains used (K_P, K_I, K_D)",
            f"{P.zn_Kp_used.printed}, {P.zn_Ki_used.printed}, {P.zn_Kd_used.printed}",
            NONE,
            f"{num(zn['Kp'])}, {num(zn['Ki'])}, {num(zn['Kd'])}",
            "preset pid-zn",
        ],
        _paper_row(
            "CHR K_P = 0.6 T_A / (K_J T_L)",
            P.chr_Kp,
            num(a.chr_paper_inputs.Kp),
            f"chien_hrones_reswick({P.T_L_s.printed}, {P.T_A_s.printed}, {P.K_J.printed}); "
            f"with identify()'s T_L, T_A, K_J: {num(a.chr_model.Kp)}",
        ),
        _paper_row(
            "CHR K_I = K_P / T_A", P.chr_Ki, num(a.chr_paper_inputs.Ki), f"with identify(): {num(a.chr_model.Ki)}"
        ),
        _paper_row(
            "CHR K_D = 0.5 K_P T_L", P.chr_Kd, num(a.chr_paper_inputs.Kd), f"with identify(): {num(a.chr_model.Kd)}"
        ),
        [
            "CHR gains used (K_P, K_I, K_D)",
            f"{P.chr_Kp_used.printed}, {P.chr_Ki_used.printed}, {P.chr_Kd_used.printed}",
            NONE,
            f"{num(chr_['Kp'])}, {num(chr_['Ki'])}, {num(chr_['Kd'])}",
            "preset pid-chr",
        ],
    ]


def _cascade_rows(runs: Runs) -> list[list[str]]:
    P, R = PAPER, RETUNED_CASCADE
    paper = cascade_gains("pi-mbpi-paper")
    tt_paper = runs.met("torque-step", "pi-mbpi-paper")
    tt_ret = runs.met("torque-step", "pi-mbpi")
    sine = SinePlan()
    step_paper = runs.met("step", "pi-mbpi-paper")
    return [
        _heading("Cascade (sections 4.2–4.3)"),
        [
            "inner PI K_P,T, K_I,T",
            f"{P.Kp_tau.printed}, {P.Ki_tau.printed}",
            NONE,
            f"{num(paper['Kp_tau'])}, {num(paper['Ki_tau'])}",
            f"preset pi-mbpi-paper; retuned: {num(R['Kp_tau'])}, {num(R['Ki_tau'])}",
        ],
        [
            "outer PI K_P,P, K_I,P",
            f"{P.Kp_pos.printed}, {P.Ki_pos.printed}",
            NONE,
            f"{num(paper['Kp_pos'])}, {num(paper['Ki_pos'])}",
            f"retuned: {num(R['Kp_pos'])}, {num(R['Ki_pos'])}, Kd_pos {num(R['Kd_pos'])}, ff {num(R['ff'])}",
        ],
        _paper_row(
            "T_T inner loop time constant (s)",
            P.T_T_s,
            num(tt_paper["T_T_s"]),
            f"torque-step run, paper gains (63.2 % time, mean over steps); retuned: {num(tt_ret['T_T_s'])}",
        ),
        [
            "torque reached after (s)",
            f"{P.torque_reached_min_s.printed}–{P.torque_reached_max_s.printed}",
            NONE,
            value_range(tt_paper["t90_per_step_s"]),
            f"90 % of each step, paper gains; retuned: {value_range(tt_ret['t90_per_step_s'])}",
        ],
        [
            "Demand 3: overshoot (%)",
            f"< {P.overshoot_max_pct.printed}",
            NONE,
            num(runs.met("step", "pi-mbpi")["overshoot_pct"]),
            f"pi-mbpi on (a); paper gains: {num(step_paper['overshoot_pct'])}",
        ],
        [
            "sine reference amplitude (rad), ω (rad/s)",
            f"{P.sine_amplitude_rad.printed}, {P.sine_omega_rad_s.printed}",
            NONE,
            f"{num(sine.amplitude_rad)}, {num(sine.omega_rad_s)}",
            "SinePlan",
        ],
        _paper_row(
            "max sine error, PID-CHR (deg)",
            P.sine_error_max_chr_deg,
            deg(runs.met("sine", "pid-chr")["max_abs_error_rad"]),
            f"(b) run; PID-ZN: {deg(runs.met('sine', 'pid-zn')['max_abs_error_rad'])}° "
            "(NOTES item 6: 'several degrees')",
        ),
        [
            "sine phase lag, PI-MBPI (deg)",
            "'nearly without lag'",
            NONE,
            num(runs.met("sine", "pi-mbpi")["phase_lag_deg"]),
            f"(b) run; paper gains: {num(runs.met('sine', 'pi-mbpi-paper')['phase_lag_deg'])}",
        ],
    ]


def _stability_rows(a: Analysis) -> list[list[str]]:
    P = PAPER
    bs = (P.B_implied.value, a.p.B)
    hz = {b: a.hurwitz[(b, GRID_J[0])] for b in bs}
    hz_load = {b: a.hurwitz[(b, GRID_J[1])] for b in bs}
    j, j_load = P.J.printed, P.J_load.printed
    r: list[list[str]] = [
        _heading("Stability (Table 1, eqs. 12–16)"),
        [
            f"B implied by K_J ≈ {P.K_J.printed} (N·cm²/kg); B r (N·m per kg/cm²)",
            f"(≈ {recomputed(P.B_implied)}; {recomputed(P.Br_implied)})",
            f"{recomputed(P.B_implied)}; {recomputed(P.Br_implied)}",
            f"{num(a.p_implied.B, 4)}; {num(a.p_implied.torque_gain_nm_per_kgcm2)}",
            "item 2",
        ],
    ]
    for i, coeff in enumerate(P.char_poly):
        r.append(
            _paper_row(
                f"a{i}",
                coeff,
                _pair({b: hz[b].char_poly[i] for b in bs}, 4),
                f"cascade_stability, paper gains, J = {j}",
            )
        )
    r.append(
        [
            "Hurwitz matrix 4th row, 2nd entry",
            printed(P.hurwitz_row4_entry2),
            f"{recomputed(P.hurwitz_row4_entry2)} (typo)",
            num(hz[P.B_implied.value].char_poly[0], 3),
            "the entry is a0",
        ]
    )
    for i, minor in enumerate(P.hurwitz_minors):
        r.append(
            _paper_row(
                f"H{i + 2}",
                minor,
                _pair({b: hz[b].hurwitz_minors[i + 1] for b in bs}),
                f"J = {j_load}: {_pair({b: hz_load[b].hurwitz_minors[i + 1] for b in bs})}",
            )
        )
    h4, h5, a5 = P.H4, P.H5, P.a5
    r.append(
        [
            "H5 / (a5 · H4)",
            f"{h5.printed} / ({a5.printed} · {h4.printed}) = {num(h5.value / (a5.value * h4.value))}",
            "1 (holds)",
            _pair({b: hz[b].hurwitz_minors[4] / (hz[b].char_poly[5] * hz[b].hurwitz_minors[3]) for b in bs}, 4),
            "last Hurwitz minor = a5 · H4",
        ]
    )
    raised = all(hz_load[b].hurwitz_minors[i] > hz[b].hurwitz_minors[i] for b in bs for i in range(5))
    r.append(
        [
            f"all minors positive; J = {j_load} raises them",
            "yes; yes",
            "yes; yes",
            f"{yes_no(all(hz[b].stable and hz_load[b].stable for b in bs))}; {yes_no(raised)}",
            "",
        ]
    )
    r.append(
        [
            "least damping ratio of the loop",
            NONE,
            NONE,
            _pair({b: hz[b].damping_min for b in bs}),
            "not in the paper; see 'Why the defaults differ'",
        ]
    )
    return r


def notes_rows(a: Analysis, runs: Runs) -> list[list[str]]:
    """The NOTES table: every number of NOTES.md, the paper's value, NOTES' recomputation and ours."""
    return [
        *_testbed_rows(a),
        *_model_rows(a, runs),
        *_derived_rows(a, runs),
        *_pid_rows(a, runs),
        *_cascade_rows(runs),
        *_stability_rows(a),
    ]


def section_notes(a: Analysis, runs: Runs) -> str:
    return (
        "## The paper's numbers\n\n"
        "Every number of `NOTES.md`: the paper's value, the NOTES recomputation where it has one, and "
        "the value computed now by the project's code (analysis functions, presets, run metrics). "
        "'item n' refers to the NOTES list of the paper's self-contradictions.\n\n" + table(HEADER, notes_rows(a, runs))
    )
