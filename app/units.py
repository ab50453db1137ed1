"""Units and labels of softarm's quantities, read from their names (the project names units in names).

One table for every interface: the server puts each field's unit and label in its OpenAPI schema
(`x-unit`, `title`), and the panel renders them from there instead of keeping its own copy.
"""

from __future__ import annotations

from typing import Any

from drivers.units import PARAM_UNITS


def _param_label(name: str) -> str:
    """A joint parameter's label: the paper's symbol as written (A, T_C, p0, dp_max), a long name in words."""
    return name if any(c.isupper() for c in name) or len(name) <= 6 else name.replace("_", " ")


# Longest suffix first: "_rad_s" before "_s", "_nm_per_rad" before "_rad", "_kgm2" before "_m".
SUFFIX_UNITS: tuple[tuple[str, str], ...] = (
    ("_nm_per_rad", "N·m/rad"),
    ("_kgcm2", "kg/cm²"),
    ("_rad_s", "rad/s"),
    ("_nm_s", "N·m·s"),
    ("_kgm2", "kg·m²"),
    ("_rad", "rad"),
    ("_deg", "°"),
    ("_pct", "%"),
    ("_percent", "%"),
    ("_nm", "N·m"),
    ("_kg", "kg"),
    ("_hz", "Hz"),
    ("_ms", "ms"),
    ("_us", "µs"),
    ("_s", "s"),
    ("_m", "m"),
    ("_n", "N"),
)
"""A name's unit by its suffix."""

NAMED: dict[str, tuple[str, str]] = {
    "iae": ("IAE", "rad·s"),
    "ise": ("ISE", "rad²·s"),
    "itae": ("ITAE", "rad·s²"),
    "saturation_fraction": ("time at the Δp limit", ""),
    "amplitude_ratio": ("amplitude ratio", ""),
    "dp_chatter_kgcm2": ("Δp chatter", "kg/cm²"),
    "max_abs_error_rad": ("max |error|", "rad"),
    "A_r2_nm_per_rad": ("A r²", "N·m/rad"),
    "model_A_r2_nm_per_rad": ("model's A r²", "N·m/rad"),
    "max_abs_error_nm": ("max |error|", "N·m"),
    "rms_error_rad": ("RMS error", "rad"),
    "rms_error_nm": ("RMS error", "N·m"),
    "T_T_s": ("T_T", "s"),
    "T_L_s": ("T_L", "s"),
    "T_A_s": ("T_A", "s"),
    "K_crit": ("K_crit", "(kg/cm²)/rad"),
    "T_crit_s": ("T_crit", "s"),
    "torque_model_error_rms_nm": ("torque model RMS error", "N·m"),
    "T_T_per_step_s": ("T_T per step", "s"),
    "TL_over_TA": ("T_L / T_A", ""),
    "K_rad_per_kgcm2": ("K", "rad/(kg/cm²)"),
    "zn_gains": ("Ziegler–Nichols gains", ""),
    "zn_pid": ("Ziegler–Nichols PID", ""),
    "zn_pi": ("Ziegler–Nichols PI", ""),
    # The joint's parameters (section 3): their units are drivers.params.PARAM_UNITS'.
    **{name: (_param_label(name), unit) for name, unit in PARAM_UNITS.items()},
    # The controllers' gains (app/control/gains.py): PID on the angle error to Δp, the cascade's
    # outer loop to a torque reference and its inner loop to Δp.
    "Kp": ("Kp", "(kg/cm²)/rad"),
    "Ki": ("Ki", "(kg/cm²)/(rad·s)"),
    "Kd": ("Kd", "(kg/cm²)·s/rad"),
    "Tf": ("Tf", "s"),
    "Kp_pos": ("Kp_pos", "N·m/rad"),
    "Ki_pos": ("Ki_pos", "N·m/(rad·s)"),
    "Kd_pos": ("Kd_pos", "N·m·s/rad"),
    "Kp_tau": ("Kp_tau", "(kg/cm²)/(N·m)"),
    "Ki_tau": ("Ki_tau", "(kg/cm²)/(N·m·s)"),
    "tau_limit": ("tau_limit", "N·m"),
    "Tv": ("Tv", "s"),
    "ff": ("ff", "(0–1)"),
    "ratio": ("ratio", "inner ticks per outer"),
    "feedback": ("feedback", ""),
    "forget_s": ("forget_s", "s"),
    "adapt_hz": ("adapt_hz", "Hz"),
    "adapt_spread": ("adapt_spread", "± share of A r²"),
    "adapt_sensors": ("adapt_sensors", "0 encoder, 1 force sensors"),
}
"""Names whose label or unit the suffix rule does not give (acronyms, ratios, the paper's symbols)."""


def unit_of(name: str) -> str:
    """The unit a name carries ("" for a pure number)."""
    if name in NAMED:
        return NAMED[name][1]
    for suffix, unit in SUFFIX_UNITS:
        if name.endswith(suffix) and len(name) > len(suffix):
            return unit
    return ""


def label_of(name: str) -> str:
    """A name for people: its words without the unit suffix ("rise_time_s" → "rise time")."""
    if name in NAMED:
        return NAMED[name][0]
    for suffix, _ in SUFFIX_UNITS:
        if name.endswith(suffix) and len(name) > len(suffix):
            name = name[: -len(suffix)]
            break
    return " ".join("Δp" if w == "dp" else w for w in name.split("_"))


def annotate_properties(schema: dict[str, Any]) -> None:
    """A model's JSON schema with each property's `title` (its label) and `x-unit` (pydantic's
    json_schema_extra hook: the OpenAPI then carries what the panel shows). A field's own
    `x-unit` or `x-label` (its json_schema_extra) wins over the name's."""
    for name, prop in schema.get("properties", {}).items():
        # pydantic titles every field from its name ("Rise Time S"): the label replaces that
        prop["title"] = prop.pop("x-label", None) or label_of(name)
        prop.setdefault("x-unit", unit_of(name))
