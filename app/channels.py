"""The recorded sample: one row per 2 kHz tick, the same in run files, the headless engine
and (later) the shared-memory ring. Names carry their units.
"""

from __future__ import annotations

TICK_HZ = 2000.0
"""The inner loop's rate, and so the rate of every recorded sample."""

CHANNELS: tuple[str, ...] = (
    "t_s",
    "reference_rad",
    "angle_rad",
    "angle_true_rad",
    "velocity_rad_s",
    "dp_cmd_kgcm2",
    "p1_kgcm2",
    "p2_kgcm2",
    "torque_est_nm",
    "torque_meas_nm",
    "torque_ref_nm",
    "inertia_kgm2",
    "fault",
    "adapt_A_ratio",  # the adaptive PI-MBPI's estimate of A r² over the model's (NaN under any other law)
    "adapt_friction_nm",  # its estimate of the tube's friction, N·m (NaN under any other law)
)
CH: dict[str, int] = {name: i for i, name in enumerate(CHANNELS)}
N_CHANNELS = len(CHANNELS)

K_T = CH["t_s"]
K_REF = CH["reference_rad"]
K_ANGLE = CH["angle_rad"]
K_ANGLE_TRUE = CH["angle_true_rad"]
K_VEL = CH["velocity_rad_s"]
K_DP = CH["dp_cmd_kgcm2"]
K_P1 = CH["p1_kgcm2"]
K_P2 = CH["p2_kgcm2"]
K_TAU_EST = CH["torque_est_nm"]
K_TAU_MEAS = CH["torque_meas_nm"]
K_TAU_REF = CH["torque_ref_nm"]
K_J = CH["inertia_kgm2"]
K_FAULT = CH["fault"]
K_ADAPT_A = CH["adapt_A_ratio"]
K_ADAPT_F = CH["adapt_friction_nm"]
