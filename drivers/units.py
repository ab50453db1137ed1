"""The units of the joint's parameters: one table, read by the parameter models' schemas
(drivers.params), app.units and so every interface. A module of its own that imports nothing,
so the CLI's parser can name units without loading pydantic."""

from __future__ import annotations

PARAM_UNITS: dict[str, str] = {
    "A": "N/m",
    "B": "N/(kg/cm²)",
    "C": "N·m·s³/rad³",
    "D": "N·m·s/rad",
    "r": "m",
    "J": "kg·m²",
    "T_C": "s",
    "K_C": "",
    "p0": "kg/cm²",
    "dp_max": "kg/cm²",
    "l_max": "m",
    "pretension": "",
    "max_contraction": "",
    # the simulator's plant beyond the joint's model (drivers/sim/params.py)
    "hysteresis": "N·m",
    "hysteresis_stiffness": "N·m/rad",
    "p_min": "kg/cm²",
    "p_max": "kg/cm²",
    "pressure_noise": "kg/cm²",
    "force_noise": "N",
    "encoder_steps": "",
    "substeps": "",
}
"""THE units of the joint's parameters ("" for a pure number): every interface reads them from here
(each field's schema carries its `x-unit`, app.units names them, the panel shows the schema's)."""
