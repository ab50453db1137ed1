"""The paper's numbers, in one table: what it prints, what NOTES.md recomputes, units and sources.

"Improved control of a humanoid arm driven by pneumatic actuators" (ISAC Soft Arm) prints every
number the project models, controls and reproduces; the team's reading notes (NOTES) collect them
and recompute the derived ones from the printed parameters. This module is that list as frozen data,
so the report, the analysis and the tests compare against one copy. Each entry keeps the digits as
printed (the report shows them as the paper does) and its value as a float.

Layering: drivers/ cannot import app/, so the plant's defaults (drivers/params.py) stay literals;
tests/app/test_paper.py checks that they are these numbers. `python -m app.paper` writes the
table as docs/paper.md (a test keeps that file equal to it), so a clone carries the numbers
and their sources.
"""

from __future__ import annotations

from dataclasses import dataclass, fields


def _parse(text: str) -> float:
    """A printed number as a float (the paper's minus sign is U+2212)."""
    return float(text.replace("−", "-"))


@dataclass(frozen=True)
class PaperNumber:
    """One number of the paper: as printed, as NOTES.md recomputes it, its unit and where it stands.

    Attributes:
        printed: The digits as the paper prints them ("0.032", "−23450"); None where the paper
            does not print the number and only NOTES.md derives it.
        unit: Its unit ("" for a pure number).
        source: Where in the paper (section, equation, figure) or NOTES.md it comes from.
        recomputed: NOTES.md's recomputation from the printed parameters, where it has one.
    """

    printed: str | None
    unit: str
    source: str
    recomputed: str | None = None

    def __post_init__(self) -> None:
        if self.printed is None and self.recomputed is None:
            raise ValueError("a paper number needs a printed or a recomputed value")
        for text in (self.printed, self.recomputed):
            if text is not None:
                _parse(text)  # a typo in the table fails at import, not in a report

    @property
    def value(self) -> float:
        """The paper's value: as printed, or NOTES.md's derivation where the paper prints none."""
        return _parse(self.printed) if self.printed is not None else self.recomputed_value

    @property
    def recomputed_value(self) -> float:
        """NOTES.md's recomputation from the printed parameters (the printed value where it has none)."""
        return _parse(self.recomputed) if self.recomputed is not None else self.value


@dataclass(frozen=True)
class PaperNumbers:
    """Every number the paper prints and NOTES.md derives, by name; `PAPER` is the one instance."""

    # Testbed (section 2)
    l_max_mm: PaperNumber = PaperNumber("210", "mm", "section 2: Shadow muscle length")
    max_contraction_pct: PaperNumber = PaperNumber("30", "%", "section 2: maximum contraction ratio")
    pretension_pct: PaperNumber = PaperNumber("15", "%", "section 2: pre-tension")
    rest_length_ratio: PaperNumber = PaperNumber("0.85", "", "section 2: l_0 = 0.85 l_max")
    r_m: PaperNumber = PaperNumber("0.019", "m", "section 2: chain wheel (printed as its diameter, used as radius)")
    p0_kgcm2: PaperNumber = PaperNumber("3", "kg/cm²", "section 2: initial (co-contraction) pressure")
    dp_max_kgcm2: PaperNumber = PaperNumber("2", "kg/cm²", "section 2: Δp varies between ±2")
    encoder_steps: PaperNumber = PaperNumber("8000", "steps/turn", "section 2: optical encoder")
    pid_rate_khz: PaperNumber = PaperNumber("2", "kHz", "section 4.1: sample rate under QNX")
    inner_rate_khz: PaperNumber = PaperNumber("2", "kHz", "section 4.3: torque loop rate")
    outer_rate_khz: PaperNumber = PaperNumber("0.2", "kHz", "section 4.3: position loop rate")
    rate_ratio: PaperNumber = PaperNumber(None, "", "NOTES testbed: inner / outer loop rates", "10")
    # Model (section 3)
    A: PaperNumber = PaperNumber("−23450", "N/m", "section 3.1, eq. 3")
    B: PaperNumber = PaperNumber("174.2", "N·cm²/kg", "section 3.1, eq. 3")
    C: PaperNumber = PaperNumber("0.0026", "N·m·s", "section 3.1, eq. 3")
    D: PaperNumber = PaperNumber("0.14", "N·m·s", "section 3.1, eq. 3")
    Ar2: PaperNumber = PaperNumber(None, "N·m/rad", "NOTES model: A r²", "−8.465")
    Br: PaperNumber = PaperNumber(None, "N·m per kg/cm²", "NOTES model: B r", "3.310")
    K_C: PaperNumber = PaperNumber("1", "", "section 3.2, eq. 4")
    T_C_s: PaperNumber = PaperNumber("0.17", "s", "section 3.2, eq. 4 (worst case, 5 m tubes)")
    J: PaperNumber = PaperNumber("0.0085", "kg·m²", "section 3.3, eq. 5 (bar only)")
    load_mass_kg: PaperNumber = PaperNumber("0.8", "kg", "section 4.1, experiment (c), Fig. 14")
    J_load: PaperNumber = PaperNumber("0.036", "kg·m²", "section 4.1, experiment (c), Fig. 14")
    # Derived (eqs. 6–8, section 3.3)
    T_J_s: PaperNumber = PaperNumber("0.032", "s", "section 3.3, eq. 7: T_J = √(−J/(A r²))", "0.03169")
    zeta: PaperNumber = PaperNumber("0.26", "", "section 3.3, eq. 7: |ζ| = |D / (2 A r² T_J)|", "0.2610")
    K_J: PaperNumber = PaperNumber("0.3", "rad per kg/cm²", "section 3.3, eq. 7: K_J = −B/(A r)", "0.391")
    step_dp_kgcm2: PaperNumber = PaperNumber("2", "kg/cm²", "section 3.3, Fig. 9: the simulated step")
    T_L_s: PaperNumber = PaperNumber("0.015", "s", "section 3.3, Fig. 10: latency", "0.0143")
    T_A_s: PaperNumber = PaperNumber("0.045", "s", "section 3.3, Fig. 10: adjustment time", "0.0451")
    TL_over_TA: PaperNumber = PaperNumber("0.36", "", "section 3.3: controllability", "0.317")
    # PID tuning (section 4.1)
    K_crit: PaperNumber = PaperNumber("1.25", "(kg/cm²)/rad", "section 4.1: Ziegler–Nichols K_P,crit")
    T_crit_s: PaperNumber = PaperNumber("0.175", "s", "section 4.1: Ziegler–Nichols T_crit")
    zn_Kp: PaperNumber = PaperNumber("0.75", "(kg/cm²)/rad", "section 4.1: K_P = 0.6 K_crit", "0.75")
    zn_Ki: PaperNumber = PaperNumber("14.3", "(kg/cm²)/(rad·s)", "section 4.1: K_I = K_P/(0.5 T_crit)", "8.57")
    zn_Kd: PaperNumber = PaperNumber("0.016", "(kg/cm²)·s/rad", "section 4.1: K_D = 0.12 K_P T_crit")
    zn_Kp_used: PaperNumber = PaperNumber("0.4", "(kg/cm²)/rad", "section 4.1: ZN, detuned")
    zn_Ki_used: PaperNumber = PaperNumber("7", "(kg/cm²)/(rad·s)", "section 4.1: ZN, detuned")
    zn_Kd_used: PaperNumber = PaperNumber("0.08", "(kg/cm²)·s/rad", "section 4.1: ZN, detuned")
    chr_Kp: PaperNumber = PaperNumber("6", "(kg/cm²)/rad", "section 4.1: CHR K_P = 0.6 T_A/(K_J T_L)")
    chr_Ki: PaperNumber = PaperNumber("120", "(kg/cm²)/(rad·s)", "section 4.1: CHR K_I = K_P/T_A", "133")
    chr_Kd: PaperNumber = PaperNumber("0.04", "(kg/cm²)·s/rad", "section 4.1: CHR K_D = 0.5 K_P T_L", "0.045")
    chr_Kp_used: PaperNumber = PaperNumber("0.2", "(kg/cm²)/rad", "section 4.1: CHR, detuned")
    chr_Ki_used: PaperNumber = PaperNumber("4.0", "(kg/cm²)/(rad·s)", "section 4.1: CHR, detuned")
    chr_Kd_used: PaperNumber = PaperNumber("0.0014", "(kg/cm²)·s/rad", "section 4.1: CHR, detuned")
    sine_error_max_chr_deg: PaperNumber = PaperNumber("18", "°", "section 4.1, experiment (b), Fig. 13: PID-CHR")
    # Demands and experiments (section 4)
    overshoot_max_pct: PaperNumber = PaperNumber("10", "%", "section 4: Demand 3, overshoot < 10 %")
    sine_amplitude_rad: PaperNumber = PaperNumber("0.15", "rad", "section 4, experiment (b): f(t) = 0.15 sin(2t)")
    sine_omega_rad_s: PaperNumber = PaperNumber("2", "rad/s", "section 4, experiment (b): f(t) = 0.15 sin(2t)")
    # Cascade (sections 4.2–4.3)
    Kp_tau: PaperNumber = PaperNumber("0.1", "(kg/cm²)/(N·m)", "section 4.3: inner PI K_P,T")
    Ki_tau: PaperNumber = PaperNumber("10", "(kg/cm²)/(N·m·s)", "section 4.3: inner PI K_I,T")
    Kp_pos: PaperNumber = PaperNumber("4.0", "N·m/rad", "section 4.3: outer PI K_P,P")
    Ki_pos: PaperNumber = PaperNumber("8.0", "N·m/(rad·s)", "section 4.3: outer PI K_I,P")
    T_T_s: PaperNumber = PaperNumber("0.025", "s", "section 4.3, Fig. 17: inner loop time constant")
    torque_reached_min_s: PaperNumber = PaperNumber("0.018", "s", "section 4.3, Fig. 17: torque reached after")
    torque_reached_max_s: PaperNumber = PaperNumber("0.02", "s", "section 4.3, Fig. 17: torque reached after")
    # Stability (section 4, Table 1, eqs. 12–16)
    B_implied: PaperNumber = PaperNumber(None, "N·cm²/kg", "NOTES item 2: the B that K_J ≈ 0.3 implies", "133.6")
    Br_implied: PaperNumber = PaperNumber(None, "N·m per kg/cm²", "NOTES item 2: B r with K_J ≈ 0.3", "2.54")
    a0: PaperNumber = PaperNumber("0.0015", "", "section 4, Hurwitz matrix: a0", "0.00145")
    a1: PaperNumber = PaperNumber("0.011", "", "section 4, Hurwitz matrix: a1", "0.0107")
    a2: PaperNumber = PaperNumber("1.7", "", "section 4, Hurwitz matrix: a2", "1.655")
    a3: PaperNumber = PaperNumber("9.5", "", "section 4, Hurwitz matrix: a3", "9.48")
    a4: PaperNumber = PaperNumber("100", "", "section 4, Hurwitz matrix: a4", "103.6")
    a5: PaperNumber = PaperNumber("200", "", "section 4, Hurwitz matrix: a5", "203.2")
    hurwitz_row4_entry2: PaperNumber = PaperNumber(
        "0.015", "", "section 4, Hurwitz matrix: row 4, entry 2 (a0)", "0.0015"
    )
    H2: PaperNumber = PaperNumber("0.0040", "", "section 4: Hurwitz minor H2", "0.00394")
    H3: PaperNumber = PaperNumber("0.030", "", "section 4: Hurwitz minor H3", "0.0287")
    H4: PaperNumber = PaperNumber("5.4", "", "section 4: Hurwitz minor H4 (printed '5, 4')", "1.89")
    H5: PaperNumber = PaperNumber("1100", "", "section 4: Hurwitz minor H5", "384")

    @property
    def char_poly(self) -> tuple[PaperNumber, ...]:
        """a0 … a5 of eq. 15's characteristic polynomial (a0 the s⁵ coefficient, as cascade_stability)."""
        return (self.a0, self.a1, self.a2, self.a3, self.a4, self.a5)

    @property
    def hurwitz_minors(self) -> tuple[PaperNumber, ...]:
        """H2 … H5 (H1 = a1 is not printed)."""
        return (self.H2, self.H3, self.H4, self.H5)

    @property
    def cascade_gains(self) -> dict[str, float]:
        """The PI-MBPI (and PI-PI) gains of section 4.3, keyed as app.control.gains.CascadeGains."""
        return {k: getattr(self, k).value for k in ("Kp_pos", "Ki_pos", "Kp_tau", "Ki_tau")}

    @property
    def zn_gains_used(self) -> dict[str, float]:
        """The detuned Ziegler–Nichols PID gains of section 4.1, keyed as PidGains."""
        return {"Kp": self.zn_Kp_used.value, "Ki": self.zn_Ki_used.value, "Kd": self.zn_Kd_used.value}

    @property
    def chr_gains_used(self) -> dict[str, float]:
        """The detuned Chien–Hrones–Reswick PID gains of section 4.1, keyed as PidGains."""
        return {"Kp": self.chr_Kp_used.value, "Ki": self.chr_Ki_used.value, "Kd": self.chr_Kd_used.value}

    def table(self) -> dict[str, PaperNumber]:
        """Every entry by name, in the order above."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


PAPER = PaperNumbers()
"""The paper's numbers."""

PAPER_TITLE = "Improved control of a humanoid arm driven by pneumatic actuators"


def markdown() -> str:
    """docs/paper.md: every number of the table, as printed, as recomputed, with its unit and source."""
    head = (f"# The paper's numbers\n\nGenerated by `python -m app.paper > docs/paper.md` from `app/paper.py`, "
            "the one table the simulator's defaults, the presets, the plans, the report and the tests read. "
            f"The paper: *{PAPER_TITLE}* (the ISAC Soft Arm's testbed: one joint, two McKibben muscles). "
            "*printed* is the number as the paper prints it (— where it prints none and the reading notes "
            "derive it); *recomputed* is the notes' recomputation from the printed parameters where they have "
            "one (where the two differ, the paper contradicts itself: `softarm report` says which matter "
            "and by how much).\n\n")  # fmt: skip
    rows = ["| name | printed | recomputed | unit | source |", "|---|---|---|---|---|"]
    for name, n in PAPER.table().items():
        rows.append(f"| `{name}` | {n.printed or '—'} | {n.recomputed or '—'} | {n.unit or '—'} | {n.source} |")
    return head + "\n".join(rows) + "\n"


if __name__ == "__main__":
    import sys

    sys.stdout.write(markdown())
