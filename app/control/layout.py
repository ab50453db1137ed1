"""Vector layouts shared by the compiled control laws and their Python callers.

Controllers keep their state, gains and model in float64 vectors so the same compiled
code runs in the headless runner and in the real-time loop, and nothing is allocated per
tick. Each vector's layout is one IntEnum (numba compiles its members as constants, so
`g[G.KP]` costs what `g[0]` does); its length is len() of the enum, so an entry is one line.
Nobody indexes these by number. numba cannot turn a member into a float: where a vector
stores one (`cs[C.LAW]`), compiled code writes `Law.OFF.value` and compares as an int.
"""

from __future__ import annotations

import enum


class Law(enum.IntEnum):
    """The control laws (what each is, takes and needs: app.control.laws.LAWS); a preset is a law plus gains."""

    OFF = 0  # safe state: Δp ramped to 0
    PID = 1  # eq. 9 on the encoder angle, driving Δp
    PI_PI = 2  # cascade, torque fed back from the force sensors
    PI_MBPI = 3  # cascade, torque from the actuator model (eq. 3)
    TORQUE = 4  # the inner torque loop alone (passive movement)
    P_ONLY = 5  # proportional position control (the Ziegler–Nichols experiment)
    RELAY = 6  # Åström–Hägglund relay on the angle error (relay auto-tuning), a plan's law only
    PI_MBPI_ADAPTIVE = 7  # PI-MBPI on an actuator model estimated online (RLS on eq. 3, 5)


@enum.unique
class G(enum.IntEnum):
    """Gains vector: every law reads its own entries; unused entries are ignored."""

    KP = 0  # PID proportional, (kg/cm²)/rad
    KI = 1  # PID integral, (kg/cm²)/(rad·s)
    KD = 2  # PID derivative, (kg/cm²)·s/rad
    TF = 3  # PID derivative filter time constant, s
    KP_POS = 4  # outer PI proportional, N·m/rad
    KI_POS = 5  # outer PI integral, N·m/(rad·s)
    KP_TAU = 6  # inner PI proportional, (kg/cm²)/(N·m)
    KI_TAU = 7  # inner PI integral, (kg/cm²)/(N·m·s)
    TAU_LIMIT = 8  # outer loop torque reference limit, N·m
    RATIO = 9  # inner ticks per outer tick (10: 2 kHz / 200 Hz)
    FF = 10  # weight of the model feedforward of the reference (0 off, 1 full)
    KD_POS = 11  # outer loop velocity feedback, N·m·s/rad
    TV = 12  # velocity observer time constant, s (bandwidth 1/Tv, lag about 2 Tv)
    TAU_SENSORS = 13  # torque law: 1 feeds back the force sensors' torque, 0 the model's
    RELAY_DP = 14  # relay amplitude d around the static Δp, kg/cm² (set by a relay plan)
    RELAY_H = 15  # relay hysteresis on the angle error, rad (set by a relay plan)
    FORGET_S = 16  # adaptive: the estimator's memory (forgetting time constant), s
    ADAPT_HZ = 17  # adaptive: the regressors' filter bandwidth, Hz
    ADAPT_SPREAD = 18  # adaptive: the estimate's admissible range, ± this fraction of the model's A r²
    ADAPT_SENSORS = 19  # adaptive: 1 regresses on the force sensors' torque (where the rig has them), 0 on J₀ φ̈


N_GAINS = len(G)

GAIN_INDEX: dict[str, G] = {
    "Kp": G.KP,
    "Ki": G.KI,
    "Kd": G.KD,
    "Tf": G.TF,
    "Kp_pos": G.KP_POS,
    "Ki_pos": G.KI_POS,
    "Kp_tau": G.KP_TAU,
    "Ki_tau": G.KI_TAU,
    "tau_limit": G.TAU_LIMIT,
    "ratio": G.RATIO,
    "ff": G.FF,
    "Kd_pos": G.KD_POS,
    "Tv": G.TV,
    "feedback": G.TAU_SENSORS,
    "forget_s": G.FORGET_S,
    "adapt_hz": G.ADAPT_HZ,
    "adapt_spread": G.ADAPT_SPREAD,
    "adapt_sensors": G.ADAPT_SENSORS,
}
"""The gains' public names (the pydantic models' fields); the relay's entries are set by its plan."""


@enum.unique
class M(enum.IntEnum):
    """Controller-side model vector (eq. 3 and eq. 4, the controller's belief about the plant)."""

    A = 0
    B = 1
    C = 2
    D = 3
    R = 4
    J = 5
    TC = 6
    DPMAX = 7
    PHIMAX = 8
    OFF_RATE = 9  # Δp ramp rate of the safe state, (kg/cm²)/s


N_MODEL = len(M)


@enum.unique
class Y(enum.IntEnum):
    """Measurement vector handed to the control tick (built from the sensor frame)."""

    ANGLE = 0  # encoder angle, rad
    P1 = 1  # muscle 1 pressure, kg/cm²
    P2 = 2  # muscle 2 pressure, kg/cm²
    TORQUE = 3  # measured torque (F₂ − F₁) r, N·m


N_MEAS = len(Y)


@enum.unique
class R(enum.IntEnum):
    """Reference vector: the plan's trajectory at this tick."""

    ANGLE = 0  # rad
    VEL = 1  # rad/s
    ACC = 2  # rad/s²
    JERK = 3  # rad/s³
    TORQUE = 4  # torque reference for the torque law, N·m


N_REF = len(R)


@enum.unique
class C(enum.IntEnum):
    """Controller state vector."""

    LAW = 0  # active law (float-coded Law)
    DP = 1  # last Δp command, kg/cm²
    TICK = 2  # inner ticks since the law started
    VEL = 3  # velocity estimate, rad/s
    ANGLE_PREV = 4  # previous encoder angle, rad (NaN before the first tick)
    I_PID = 5  # PID integral term (output units)
    DTERM = 6  # PID filtered derivative term (output units)
    I_POS = 7  # outer PI integral (N·m)
    I_TAU = 8  # inner PI integral (kg/cm²)
    TAU_REF = 9  # torque reference held from the last outer tick, N·m
    TAU_FB = 10  # torque fed back to the inner loop at the last tick, N·m
    TAU_EST = 11  # actuator model torque (eq. 3) at the last tick, N·m
    FAULT = 12  # latched fault code (0: none)
    FAULT_T = 13  # time of the trip, s
    T = 14  # time of the last tick, s
    DP_MEAS = 15  # measured Δp = (p₂ − p₁)/2, kg/cm²
    ANGLE_HAT = 16  # velocity observer's angle estimate, rad
    RELAY = 17  # relay output side, +1 or −1
    # The adaptive law's estimator (app.control._adapt): θ = (A r² over the model's, the tube's
    # friction F_c in N·m), its covariance, and the regressor filters' states.
    TH_A = 18  # estimated A r² over the model's (B r, J, C, D stay the model's)
    TH_F = 19  # estimated friction level F_c, N·m (the tube's Coulomb-like friction)
    P_AA = 20  # the estimate's covariance (symmetric 2 × 2, normalised units)
    P_AF = 21
    P_FF = 22
    F_PHI = 23  # the regressors' filter H = ω²/(s + ω)²: H φ
    F_PHI_D = 24  # s H φ (the filtered velocity)
    F_DP = 25  # H Δp_meas
    F_DP_D = 26  # s H Δp_meas
    F_V3 = 27  # H φ̇³ (the observer's velocity cubed)
    F_V3_D = 28  # s H φ̇³
    F_SGN = 29  # H sign(φ̇) (the friction's regressor)
    F_SGN_D = 30  # s H sign(φ̇)
    ADAPT_N = 31  # estimator updates since the law started (it freezes without excitation)
    F_TQ = 32  # H τ_meas (the force sensors' torque, where the estimator regresses on it)
    F_TQ_D = 33  # s H τ_meas


N_CSTATE = len(C)


class Fault(enum.IntEnum):
    """Why the controller went to the safe state; latched until reset."""

    NONE = 0
    SENSOR_NAN = 1  # a sensor value was NaN or infinite
    ANGLE_LIMIT = 2  # the joint left its limits less the margin
    BAD_REFERENCE = 3  # the reference was NaN or infinite
    ESTOP = 4  # emergency stop
    DRIVER = 5  # the driver reported an error
    SENSOR_TIMEOUT = 6  # no new sensor packet for longer than the timeout
    FROZEN_ENCODER = 7  # the encoder stopped while the pressures said the joint must move
    ENCODER_JUMP = 8  # the encoder moved implausibly far in one tick
    PRESSURE_RATE = 9  # a muscle pressure changed faster than the valves can
    PRESSURE_RANGE = 10  # a muscle pressure or the measured Δp left its range


FAULT_NAMES: dict[Fault, str] = {
    Fault.NONE: "none",
    Fault.SENSOR_NAN: "sensor-nan",
    Fault.ANGLE_LIMIT: "angle-limit",
    Fault.BAD_REFERENCE: "bad-reference",
    Fault.ESTOP: "estop",
    Fault.DRIVER: "driver-error",
    Fault.SENSOR_TIMEOUT: "sensor-timeout",
    Fault.FROZEN_ENCODER: "frozen-encoder",
    Fault.ENCODER_JUMP: "encoder-jump",
    Fault.PRESSURE_RATE: "pressure-rate",
    Fault.PRESSURE_RANGE: "pressure-range",
}
