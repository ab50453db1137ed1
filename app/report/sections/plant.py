"""Section "The simulator's plant": the fitted muscles, friction, sensors and integration."""

from __future__ import annotations

from app.experiments.plans import LoadPlan
from app.experiments.runner import TICK_HZ
from app.report._markdown import num, pct, table
from app.report.derived import Analysis
from app.report.runs import Runs


def section_plant(a: Analysis, runs: Runs) -> str:
    f, pl, p = a.fit, a.plant, a.p
    k_crit = runs.met("critical-gain", "p-only")["K_crit"]
    j_load = float(runs.ch("load", "pi-mbpi")["inertia_kgm2"].max())
    tau_max = p.torque_gain_nm_per_kgcm2 * p.dp_max
    rows = [
        ["D0 (mm)", num(f.D0_m * 1e3), "muscle diameter before displacement (eq. 1)"],
        ["a", num(f.a), "eq. 1, from a = 3π / (4 tan² θ0)"],
        ["b", num(f.b), "eq. 1, from b = π / (4 sin² θ0)"],
        ["braid angle θ0 (deg)", num(f.braid_angle_deg), "closes the McKibben relations"],
        ["zero-force contraction", pct(f.zero_force_contraction), "%; (1 − ε)² = b/a"],
        [
            "friction (Dahl) Coulomb level (N·m)",
            num(pl.hysteresis),
            f"{pct(pl.hysteresis / tau_max)} % of the full-scale torque B r Δp_max = {num(tau_max)} N·m",
        ],
        [
            "friction pre-sliding stiffness (N·m/rad)",
            num(pl.hysteresis_stiffness),
            f"vs the muscles' |A r²| = {num(-p.stiffness_nm_per_rad)} N·m/rad",
        ],
        ["pressure sensor noise 1σ (kg/cm²)", num(pl.pressure_noise), ""],
        ["force sensor noise 1σ (N)", num(pl.force_noise), ""],
        ["encoder resolution (deg)", num(360.0 / pl.encoder_steps), f"{pl.encoder_steps} steps/turn"],
        ["muscle pressure range (kg/cm²)", f"{num(pl.p_min)}–{num(pl.p_max)}", ""],
        ["integration rate (kHz)", num(TICK_HZ * pl.substeps / 1e3), f"{pl.substeps} substeps per 2 kHz tick"],
        ["load arm (m)", num(pl.load_arm_m), f"{num(LoadPlan().mass_kg)} kg there makes J = {num(j_load)} kg·m²"],
    ]
    return "\n\n".join(
        [
            "## The simulator's plant",
            "Two Bridgestone muscles (eq. 1) whose D0, a, b are fitted (fit_bridgestone) so that the small-signal "
            "stiffness and pressure gain at rest equal eq. 3's A r² and B r; the PCU is eq. 4's lag; friction "
            "between cord and tube is a Dahl model (the hysteresis the paper mentions); sensors are noisy and "
            "the encoder quantised.",
            table(["quantity", "value", "note"], rows),
            f"The friction matters: it moves the P-only critical gain from {num(a.critical_frictionless.K_crit)} "
            f"(no friction, close to the linear model's {num(a.ultimate.K_crit)}) to {num(k_crit)}, because small "
            "oscillations die out in the friction's pre-sliding regime (whose stiffness is many times the "
            "muscles') and only a large, saturated limit cycle is sustained.",
        ]
    )
