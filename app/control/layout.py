"""Vector layouts shared by the compiled control laws and their Python callers.

Controllers keep their state, gains and model in float64 vectors so the same compiled
code runs in the headless runner and in the real-time loop, and nothing is allocated per
tick. Python code never indexes these by number: it uses the names here.
"""

from __future__ import annotations

import enum


class Law(enum.IntEnum):
    """The control laws; a controller preset is a law plus its gains."""

    OFF = 0  # safe state: Δp ramped to 0
    PID = 1  # eq. 9 on the encoder angle, driving Δp
    PI_PI = 2  # cascade, torque fed back from the force sensors
    PI_MBPI = 3  # cascade, torque from the actuator model (eq. 3)
    TORQUE = 4  # the inner torque loop alone (passive movement)
    P_ONLY = 5  # proportional position control (the Ziegler–Nichols experiment)
    RELAY = 6  # Åström–Hägglund relay on the angle error (relay auto-tuning), a plan's law only


LAW_NAMES: dict[Law, str] = {
    Law.OFF: "off",
    Law.PID: "pid",
    Law.PI_PI: "pi-pi",
    Law.PI_MBPI: "pi-mbpi",
    Law.TORQUE: "torque",
    Law.P_ONLY: "p-only",
    Law.RELAY: "relay",
}

# Gains vector: every law reads its own entries; unused entries are ignored.
G_KP = 0  # PID proportional, (kg/cm²)/rad
G_KI = 1  # PID integral, (kg/cm²)/(rad·s)
G_KD = 2  # PID derivative, (kg/cm²)·s/rad
G_TF = 3  # PID derivative filter time constant, s
G_KP_POS = 4  # outer PI proportional, N·m/rad
G_KI_POS = 5  # outer PI integral, N·m/(rad·s)
G_KP_TAU = 6  # inner PI proportional, (kg/cm²)/(N·m)
G_KI_TAU = 7  # inner PI integral, (kg/cm²)/(N·m·s)
G_TAU_LIMIT = 8  # outer loop torque reference limit, N·m
G_RATIO = 9  # inner ticks per outer tick (10: 2 kHz / 200 Hz)
G_FF = 10  # weight of the model feedforward of the reference (0 off, 1 full)
G_KD_POS = 11  # outer loop velocity feedback, N·m·s/rad
G_TV = 12  # velocity observer time constant, s (bandwidth 1/Tv, lag about 2 Tv)
G_TAU_SENSORS = 13  # torque law: 1 feeds back the force sensors' torque, 0 the model's
G_RELAY_DP = 14  # relay amplitude d around the static Δp, kg/cm² (set by a relay plan)
G_RELAY_H = 15  # relay hysteresis on the angle error, rad (set by a relay plan)
N_GAINS = 16

GAIN_INDEX: dict[str, int] = {
    "Kp": G_KP,
    "Ki": G_KI,
    "Kd": G_KD,
    "Tf": G_TF,
    "Kp_pos": G_KP_POS,
    "Ki_pos": G_KI_POS,
    "Kp_tau": G_KP_TAU,
    "Ki_tau": G_KI_TAU,
    "tau_limit": G_TAU_LIMIT,
    "ratio": G_RATIO,
    "ff": G_FF,
    "Kd_pos": G_KD_POS,
    "Tv": G_TV,
    "feedback": G_TAU_SENSORS,
}

# Controller-side model vector (eq. 3 and eq. 4, the controller's belief about the plant).
M_A = 0
M_B = 1
M_C = 2
M_D = 3
M_R = 4
M_J = 5
M_TC = 6
M_DPMAX = 7
M_PHIMAX = 8
M_OFF_RATE = 9  # Δp ramp rate of the safe state, (kg/cm²)/s
N_MODEL = 10

# Measurement vector handed to the control tick (built from the sensor frame).
Y_ANGLE = 0  # encoder angle, rad
Y_P1 = 1  # muscle 1 pressure, kg/cm²
Y_P2 = 2  # muscle 2 pressure, kg/cm²
Y_TORQUE = 3  # measured torque (F₂ − F₁) r, N·m
N_MEAS = 4

# Reference vector: the plan's trajectory at this tick.
R_ANGLE = 0  # rad
R_VEL = 1  # rad/s
R_ACC = 2  # rad/s²
R_JERK = 3  # rad/s³
R_TORQUE = 4  # torque reference for the torque law, N·m
N_REF = 5

# Controller state vector.
C_LAW = 0  # active law (float-coded Law)
C_DP = 1  # last Δp command, kg/cm²
C_TICK = 2  # inner ticks since the law started
C_VEL = 3  # velocity estimate, rad/s
C_ANGLE_PREV = 4  # previous encoder angle, rad (NaN before the first tick)
C_I = 5  # PID integral term (output units)
C_DTERM = 6  # PID filtered derivative term (output units)
C_I_POS = 7  # outer PI integral (N·m)
C_I_TAU = 8  # inner PI integral (kg/cm²)
C_TAU_REF = 9  # torque reference held from the last outer tick, N·m
C_TAU_FB = 10  # torque fed back to the inner loop at the last tick, N·m
C_TAU_EST = 11  # actuator model torque (eq. 3) at the last tick, N·m
C_FAULT = 12  # latched fault code (0: none)
C_FAULT_T = 13  # time of the trip, s
C_T = 14  # time of the last tick, s
C_DP_MEAS = 15  # measured Δp = (p₂ − p₁)/2, kg/cm²
C_ANGLE_HAT = 16  # velocity observer's angle estimate, rad
C_RELAY = 17  # relay output side, +1 or −1
N_CSTATE = 18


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
