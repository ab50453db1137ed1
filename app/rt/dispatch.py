"""The loop's command dispatch: the mailbox read in order, each command by its rule, each answered.

A table (`RULES`): per command kind, its handler and whether it is taken while the rig is
tripped or while a plan runs. The checks every command shares (a preset's index, finite gains,
the trip, the plan) run here once, before any handler; the handlers change the loop through its
methods (app.rt.loop.ControlLoop) and a preset's stored gains. Between two ticks, never during one.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from app.control.gains import PRESETS
from app.control.layout import Fault, G, M
from app.experiments.program import (
    MAX_LOAD_KG,
    MAX_PATH_WORDS,
    MAX_STEPS,
    MIN_SEGMENT_S,
    PATH_COLS,
    PROGRAM_LEN,
    Prog,
    ProgKind,
    angle_extent_rad,
    path_column_at,
    path_columns,
    path_extent_rad,
    path_joint,
    path_size,
    plan_gains,
)
from app.names import PRESET_NAMES
from app.rt import shm
from app.rt.commands import Cmd, Reason, gains_ok
from drivers.protocol import Capabilities

if TYPE_CHECKING:
    from app.rt.loop import ControlLoop

log = logging.getLogger(__name__)

_PROG_KINDS = frozenset(float(k) for k in ProgKind)
_PUBLISHES_GAINS = frozenset((Cmd.CONTROLLER, Cmd.GAINS, Cmd.PLAN, Cmd.RESET))


class Mail(NamedTuple):
    """A mailbox command as its handler takes it."""

    a: np.ndarray  # its scalar arguments
    payload: np.ndarray  # its gains, or a plan's program and gains
    slot: int  # its mailbox slot (a text: a run's metadata, a model)
    t: float  # the loop's time, s
    idx: int  # the preset it names (-1: none)
    running: bool  # whether a plan runs
    joint: int  # the joint it addresses (its index in the rig)


@dataclass(frozen=True)
class Rule:
    """How the loop takes a command: its handler, and whether it is taken while the rig is tripped
    or while a plan runs (else refused, TRIPPED or PLAN_RUNNING); `preset`: its first argument is a
    preset's index and its payload carries gains, both checked first."""

    handler: Callable[[ControlLoop, Mail], Reason]
    when_tripped: bool
    while_running: bool
    preset: bool = False
    rig_wide: bool = False  # the whole rig's (a stop, a reset, a recording): its joint word is not read


def handle_commands(loop: ControlLoop, t: float) -> None:
    """Take every command the clients have completed since the last call, in order, and answer each.

    State and gains are published before the acknowledgement: a client that sees the answer
    reads a state that already includes what it answers (a reset, a switch)."""
    w = loop.writer
    assert w is not None
    tail = int(w.header[shm.HeaderWord.CMD_TAIL])
    while loop.cmd_done < tail:
        n = loop.cmd_done + 1
        slot = n % shm.MAILBOX_SLOTS
        row = w.mailbox[slot]
        if int(row[shm.MailWord.SEQ]) != n:
            break  # the client is still writing it: next tick
        kind = int(row[shm.MailWord.KIND])
        try:
            reason = dispatch(loop, kind, row, slot, t)
        except Exception:  # a command must never take the loop down
            log.exception("command %d failed", n)
            reason = Reason.INVALID_VALUE
        loop.cmd_done = n
        if kind in _PUBLISHES_GAINS:
            loop.publish_gains()
        loop.publish_state(t)
        ack = w.acks[slot]
        ack[shm.AckWord.STATUS] = float(shm.AckStatus.APPLIED if reason == Reason.NONE else shm.AckStatus.REFUSED)
        ack[shm.AckWord.REASON] = float(reason)
        ack[shm.AckWord.T_S] = t
        ack[shm.AckWord.WALL_NS] = time.time_ns()
        ack[shm.AckWord.SEQ] = n


def dispatch(loop: ControlLoop, kind: int, row: np.ndarray, slot: int, t: float) -> Reason:
    """One mailbox command by its rule: a preset's index and gains checked, then refused while
    tripped or while a plan runs unless the rule takes it then, then its handler."""
    rule = RULES.get(kind)
    if rule is None:
        return Reason.UNKNOWN_COMMAND
    a = row[shm.MailWord.ARG0 : shm.MailWord.ARG0 + shm.N_MAILBOX_SCALARS]
    payload = row[shm.MailWord.PAYLOAD :]
    running = loop.plan_running
    word = float(row[shm.MailWord.JOINT])
    joint = 0 if math.isnan(word) or rule.rig_wide else int(word) if word.is_integer() else -1
    if not 0 <= joint < len(loop.joints):
        return Reason.UNKNOWN_JOINT
    mail = Mail(a, payload, slot, t, -1, running, joint)
    if rule.preset:
        idx = int(a[0]) if math.isfinite(a[0]) else -1
        if not 0 <= idx < len(PRESET_NAMES):
            return Reason.UNKNOWN_CONTROLLER
        if not gains_ok(payload[PROGRAM_LEN:] if kind == Cmd.PLAN else payload):
            return Reason.INVALID_VALUE
        mail = mail._replace(idx=idx)
    if not rule.when_tripped and loop.tripped:
        return Reason.TRIPPED
    if not rule.while_running and running:
        return Reason.PLAN_RUNNING
    return rule.handler(loop, mail)


def _path_joints(loop: ControlLoop, prog: np.ndarray, joint: int) -> list[int] | None:
    """The joints a plan's program drives: a path's columns' (each a joint of the rig, once, the run's
    joint among them), else the command's joint; None when a path names them wrongly."""
    n, kind = prog[Prog.NSTEPS], prog[Prog.KIND]
    if not math.isfinite(kind) or int(kind) != ProgKind.ANGLE_PATH:
        return [joint]  # program_reason refuses a non-finite kind
    cols = prog[PATH_COLS]
    if not (math.isfinite(n) and math.isfinite(cols) and n == int(n) and cols == int(cols) and cols >= 1):
        return None
    if path_size(int(n), int(cols)) > MAX_PATH_WORDS or n < 1:
        return None
    words = [float(prog[path_column_at(int(n), c)]) for c in range(int(cols))]
    if not all(math.isfinite(w) and w == int(w) for w in words):
        return None
    driven = [path_joint(prog, c) for c in range(int(cols))]
    if len(set(driven)) != len(driven) or joint not in driven:
        return None
    if not all(0 <= j < len(loop.joints) for j in driven):
        return None
    times = prog[Prog.STEPS : Prog.STEPS + int(n)]
    if not (np.all(np.diff(times) >= MIN_SEGMENT_S) and times[0] >= MIN_SEGMENT_S):
        return None  # a segment shorter than an outer tick: its feedforward would be enormous, or NaN
    return driven


def program_reason(prog: np.ndarray, angle_limit_rad: float, caps: Capabilities) -> Reason:
    """Why a plan's program cannot run here (Reason.NONE if it can), checked once at its start.

    Finite and well formed (the compiled code indexes by its step count), its reference
    within this rig's joint limits, and the driver features it needs present.
    """
    finite = np.isfinite(prog)
    finite[Prog.CLAMP] = not math.isinf(prog[Prog.CLAMP])  # NaN: the joint free
    n_steps, load_kg = prog[Prog.NSTEPS], prog[Prog.LOAD_KG]
    if not finite.all() or prog[Prog.DURATION] <= 0.0 or prog[Prog.KIND] not in _PROG_KINDS:
        return Reason.INVALID_VALUE
    if n_steps != int(n_steps) or not 0 <= n_steps <= MAX_STEPS or not 0.0 <= load_kg <= MAX_LOAD_KG:
        return Reason.INVALID_VALUE
    if angle_extent_rad(prog) > angle_limit_rad:
        return Reason.OUT_OF_LIMITS
    if (math.isfinite(prog[Prog.CLAMP]) and caps.clamp is None) or (load_kg > 0.0 and caps.load is None):
        return Reason.NOT_SIMULATOR
    return Reason.NONE


# -- the handlers ---------------------------------------------------------------------------


def _estop(loop: ControlLoop, mail: Mail) -> Reason:
    loop.trip(Fault.ESTOP, mail.t)
    if mail.running:
        loop.finish_plan(shm.PlanStatus.ABORTED)
    return Reason.NONE


def _reset(loop: ControlLoop, mail: Mail) -> Reason:
    loop.reset_trip()
    return Reason.NONE


def _record(loop: ControlLoop, mail: Mail) -> Reason:
    loop.record(bool(mail.a[0]), mail.slot)
    return Reason.NONE


def _abort(loop: ControlLoop, mail: Mail) -> Reason:
    if not mail.running:
        return Reason.NO_PLAN
    loop.finish_plan(shm.PlanStatus.ABORTED)
    return Reason.NONE


def _gains(loop: ControlLoop, mail: Mail) -> Reason:
    jt = loop.joint(mail.joint)
    name = PRESET_NAMES[mail.idx]
    g = jt.preset_gains(name, mail.payload)
    if mail.idx == jt.controller and jt.lacks_sensors(PRESETS[name].law, g):
        return Reason.NO_SENSOR  # its controller (the switch below turns it on) would read what the joint lacks
    jt.gains[name][:] = g
    if mail.idx == jt.controller:
        jt.switch(mail.idx, None)
    return Reason.NONE


def _model(loop: ControlLoop, mail: Mail) -> Reason:
    return loop.set_model(mail.slot, mail.joint)


def _controller(loop: ControlLoop, mail: Mail) -> Reason:
    jt = loop.joint(mail.joint)
    name = PRESET_NAMES[mail.idx]
    g = jt.preset_gains(name, mail.payload)
    if jt.lacks_sensors(PRESETS[name].law, g):
        return Reason.NO_SENSOR
    loop.switch(mail.idx, mail.payload, mail.joint)
    return Reason.NONE


def _setpoint(loop: ControlLoop, mail: Mail) -> Reason:
    angle = float(mail.a[0])
    if not math.isfinite(angle):
        return Reason.INVALID_VALUE
    if abs(angle) > loop.joint(mail.joint).m[M.PHIMAX]:
        return Reason.OUT_OF_LIMITS
    loop.hold(angle, mail.joint)
    return Reason.NONE


def _torque(loop: ControlLoop, mail: Mail) -> Reason:
    torque = float(mail.a[0])
    if not math.isfinite(torque) or abs(torque) > loop.joint(mail.joint).g[G.TAU_LIMIT]:
        return Reason.INVALID_VALUE
    loop.set_torque_reference(torque, mail.joint)
    return Reason.NONE


def _load(loop: ControlLoop, mail: Mail) -> Reason:
    return loop.attach_load(float(mail.a[0]), mail.joint)


def _plant(loop: ControlLoop, mail: Mail) -> Reason:
    return loop.change_plant(float(mail.a[0]), float(mail.a[1]), mail.joint)


def _plan(loop: ControlLoop, mail: Mail) -> Reason:
    prog = mail.payload[:PROGRAM_LEN]
    jt = loop.joint(mail.joint)
    driven = _path_joints(loop, prog, mail.joint)
    if driven is None:
        return Reason.INVALID_VALUE
    for c, j in enumerate(driven):  # each joint the plan drives: its limits, its sensors
        dj = loop.joint(j)
        if not path_columns(prog):
            reason = program_reason(prog, float(dj.m[M.PHIMAX]), jt.caps)
        else:
            reason = program_reason(prog, math.inf, jt.caps)
            if reason == Reason.NONE and path_extent_rad(prog, c) > dj.m[M.PHIMAX]:
                reason = Reason.OUT_OF_LIMITS
        if reason != Reason.NONE:
            return reason
        name = PRESET_NAMES[mail.idx]
        g = dj.preset_gains(name, mail.payload[PROGRAM_LEN:])
        try:
            if dj.lacks_sensors(plan_gains(prog, PRESETS[name].law, g), g):
                return Reason.NO_SENSOR
        except ValueError:
            return Reason.NO_TORQUE_LOOP
    return loop.start_plan(mail.idx, prog, mail.payload[PROGRAM_LEN:], mail.slot, mail.t, mail.joint)


RULES: dict[int, Rule] = {
    # The safe side is always taken: an e-stop, a reset, the recorder's flag, an abort.
    Cmd.ESTOP: Rule(_estop, when_tripped=True, while_running=True, rig_wide=True),
    Cmd.RESET: Rule(_reset, when_tripped=True, while_running=True, rig_wide=True),
    Cmd.RECORD: Rule(_record, when_tripped=True, while_running=True, rig_wide=True),
    Cmd.ABORT: Rule(_abort, when_tripped=True, while_running=True, rig_wide=True),
    # Gains and a model may be set while tripped (they move nothing), never under a plan.
    Cmd.GAINS: Rule(_gains, when_tripped=True, while_running=False, preset=True),
    Cmd.MODEL: Rule(_model, when_tripped=True, while_running=False),
    # What moves the rig: refused while tripped or while a plan runs.
    Cmd.CONTROLLER: Rule(_controller, when_tripped=False, while_running=False, preset=True),
    Cmd.SETPOINT: Rule(_setpoint, when_tripped=False, while_running=False),
    Cmd.TORQUE: Rule(_torque, when_tripped=False, while_running=False),
    Cmd.LOAD: Rule(_load, when_tripped=False, while_running=False),
    Cmd.PLANT: Rule(_plant, when_tripped=False, while_running=False),
    Cmd.PLAN: Rule(_plan, when_tripped=False, while_running=False, preset=True),
}
"""Every mailbox command's rule: the loop's dispatch (an unknown kind is UNKNOWN_COMMAND)."""
