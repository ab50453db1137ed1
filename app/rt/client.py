"""A client of the control process: telemetry from the segment, commands into its mailbox.

What the API server, the recorder, scripts and tests use. Inputs are validated here with
the project's pydantic models (a bad value never reaches the loop), then written to the
mailbox under a file lock; the loop answers every command with applied or refused.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from app.control.gains import resolve
from app.control.layout import N_GAINS
from app.experiments.plans import PathPlan, Plan, check_plan_controller, controller_of, runs_controller
from app.experiments.program import path_extent_rad
from app.experiments.runfile import new_run_id
from app.rt import shm, trips
from app.rt.commands import REASON_TEXT, Cmd, Reason, pack_gains
from drivers.params import JointParams


@dataclass(frozen=True)
class Ack:
    """The loop's answer to one command."""

    seq: int
    applied: bool
    reason: str
    t_s: float
    wall_ns: int


@dataclass(frozen=True)
class Trip:
    """A latched trip as the loop published it: fault code, cause name, time, and what the check saw."""

    fault: int
    cause: str
    t_s: float
    detail: str | None

    def sentence(self) -> str:
        return trips.sentence(self.fault, self.t_s, self.detail)


class CommandRefusedError(RuntimeError):
    """The loop refused a command; the message says why."""


class Command(NamedTuple):
    """One validated command, ready for the mailbox (built by the client's `*_command` methods)."""

    kind: Cmd
    args: tuple[float, ...] = ()
    payload: np.ndarray | None = None
    text: str = ""
    joint: int | None = None  # the rig's joint it addresses, by index (None: the first)


class ControlClient:
    """Talks to the control process publishing segment `name`."""

    def __init__(self, name: str | None = None) -> None:
        """The client of segment `name`; None: the settings' (SOFTARM_SEGMENT, .env), as every
        entry point reads it."""
        if name is None:
            from app.settings import load_settings

            name = load_settings().segment
        self.seg = shm.SegmentReader(name, writable=True)
        self.name = name
        self.lock = shm.MailboxLock(name)
        self.presets: list[str] = list(self.seg.info.get("presets", []))

    def close(self) -> None:
        self.seg.close()

    # -- telemetry -----------------------------------------------------------------------

    def state(self) -> dict[str, float]:
        return self.seg.read_state()

    def stats(self) -> dict[str, float]:
        return self.seg.read_stats()

    def latest(self, joint: int = 0) -> dict[str, float] | None:
        """The newest sample of a joint (the first by default), by channel."""
        row = self.seg.latest()
        return (
            None if row is None else dict(zip(self.seg.channels, self.seg.joint_row(row, joint).tolist(), strict=True))
        )

    def joint_states(self) -> list[dict[str, float]]:
        """Each joint's state fields, in the rig's order."""
        return self.seg.read_joint_states()

    def on_joint(self, cmd: Command, joint: str | None) -> Command:
        """The command addressed to the rig's joint named `joint` (None: the first); ValueError
        naming the rig's joints for a name it lacks."""
        try:
            index = self.seg.joint_index(joint)
        except shm.SegmentError as exc:
            raise ValueError(str(exc)) from None
        return cmd._replace(joint=index)

    def fault_name(self, code: float) -> str:
        return str(self.seg.info["faults"].get(str(int(code)), f"fault {int(code)}"))

    def trip(self) -> Trip | None:
        """The latched trip (None: none): its cause, time and detail (None for the moment, under
        100 ms, before the loop has described it)."""
        st = self.state()
        fault = int(st["fault"])
        if not fault:
            return None
        _, text = self.seg.read_doc(shm.DOC_TRIP)
        t_s = float(st["fault_t_s"])
        return Trip(fault, self.fault_name(fault), t_s, trips.decode(text, fault, t_s))

    def reason_text(self, reason: Reason) -> str:
        """A refusal in words; a tripped loop's names its trip and how to reset it."""
        if reason != Reason.TRIPPED:
            return REASON_TEXT[reason]
        trip = self.trip()
        what = f" ({trip.sentence()})" if trip is not None else ""
        return f"{REASON_TEXT[reason]}{what}: {trips.HOW_TO_RESET}"

    # -- commands ------------------------------------------------------------------------

    def send(
        self,
        kind: Cmd,
        args: tuple[float, ...] = (),
        payload: np.ndarray | None = None,
        text: str = "",
        joint: int | None = None,
    ) -> int:
        """Write one command (to the rig's joint `joint`, by index; None: the first); returns its
        number. Raises if the mailbox is full."""
        seg = self.seg
        with self.lock:
            n = int(seg.header[shm.HeaderWord.CMD_TAIL]) + 1
            done = int(seg.read_state()["cmd_done"])
            if n - done > shm.MAILBOX_SLOTS - 1:
                raise CommandRefusedError("mailbox full: the control loop is not taking commands")
            slot = n % shm.MAILBOX_SLOTS
            row = seg.mailbox[slot]
            row[shm.MailWord.SEQ] = 0.0
            row[shm.MailWord.KIND] = float(kind)
            row[shm.MailWord.ARG0 : shm.MailWord.ARG0 + shm.N_MAILBOX_SCALARS] = math.nan
            for i, a in enumerate(args):
                row[shm.MailWord.ARG0 + i] = a
            row[shm.MailWord.JOINT] = math.nan if joint is None else float(joint)
            row[shm.MailWord.PAYLOAD :] = 0.0
            if payload is not None:
                row[shm.MailWord.PAYLOAD : shm.MailWord.PAYLOAD + payload.size] = payload
            raw = text.encode()
            if len(raw) > shm.MAILBOX_TEXT_BYTES - 1:
                raise ValueError(f"metadata: at most {shm.MAILBOX_TEXT_BYTES - 1} bytes of JSON (got {len(raw)})")
            seg.mailbox_text[slot, :] = 0
            seg.mailbox_text[slot, : len(raw)] = np.frombuffer(raw, dtype=np.uint8)
            row[shm.MailWord.SEQ] = float(n)
            seg.header[shm.HeaderWord.CMD_TAIL] = n
        return n

    def wait(self, seq: int, timeout_s: float = 2.0) -> Ack:
        """Block until the loop answered command `seq` (TimeoutError if it does not)."""
        slot = seq % shm.MAILBOX_SLOTS
        ack = self.seg.acks[slot]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if int(ack[shm.AckWord.SEQ]) == seq:
                status, reason = int(ack[shm.AckWord.STATUS]), Reason(int(ack[shm.AckWord.REASON]))
                return Ack(
                    seq,
                    status == shm.AckStatus.APPLIED,
                    self.reason_text(reason),
                    float(ack[shm.AckWord.T_S]),
                    int(ack[shm.AckWord.WALL_NS]),
                )
            time.sleep(0.0002)
        raise TimeoutError(f"command {seq}: no answer from the control loop within {timeout_s} s")

    async def wait_async(self, seq: int, timeout_s: float = 2.0) -> Ack:
        """`wait` for an event loop: no thread, so no hop and no queueing for the GIL.

        The loop answers within a tick or two, so it yields to the other tasks without
        sleeping for the first 5 ms (asyncio's timers are 1 ms coarse), then polls each 1 ms.
        """
        slot = seq % shm.MAILBOX_SLOTS
        ack = self.seg.acks[slot]
        start = time.monotonic()
        while int(ack[shm.AckWord.SEQ]) != seq:
            waited = time.monotonic() - start
            if waited > timeout_s:
                raise TimeoutError(f"command {seq}: no answer from the control loop within {timeout_s} s")
            await asyncio.sleep(0.0 if waited < 0.005 else 0.001)
        return self.wait(seq, timeout_s)

    def call(self, cmd: Command, check: bool = True, timeout_s: float = 2.0) -> Ack:
        """Send a command and wait for the loop's answer; CommandRefusedError if refused and check."""
        return self._checked(cmd, self.wait(self.send(*cmd), timeout_s), check)

    async def acall(self, cmd: Command, check: bool = True, timeout_s: float = 2.0) -> Ack:
        """`call` for an event loop."""
        return self._checked(cmd, await self.wait_async(self.send(*cmd), timeout_s), check)

    @staticmethod
    def _checked(cmd: Command, ack: Ack, check: bool) -> Ack:
        if check and not ack.applied:
            raise CommandRefusedError(f"{cmd.kind.name.lower()}: refused: {ack.reason}")
        return ack

    def _index(self, controller: str) -> int:
        if controller not in self.presets:
            raise ValueError(f"controller: unknown {controller!r}; allowed: {', '.join(self.presets)}")
        return self.presets.index(controller)

    @staticmethod
    def _gains_payload(controller: str, gains: dict[str, Any] | None) -> np.ndarray:
        """(values, mask) of the overridden gains, validated for the controller."""
        resolve(controller, gains)  # ValueError naming the field
        buf = np.zeros(2 * N_GAINS)
        pack_gains(dict(gains or {}), buf)
        return buf

    # Each command has a builder (validates, raises ValueError naming the field) and a
    # blocking shorthand; an event loop sends the builder's Command with `acall`.

    def controller_command(self, controller: str, gains: dict[str, Any] | None = None) -> Command:
        return Command(Cmd.CONTROLLER, (self._index(controller),), self._gains_payload(controller, gains))

    def set_controller(self, controller: str, gains: dict[str, Any] | None = None, **kw: Any) -> Ack:
        return self.call(self.controller_command(controller, gains), **kw)

    def gains_command(self, controller: str, gains: dict[str, Any]) -> Command:
        return Command(Cmd.GAINS, (self._index(controller),), self._gains_payload(controller, gains))

    def set_gains(self, controller: str, gains: dict[str, Any], **kw: Any) -> Ack:
        return self.call(self.gains_command(controller, gains), **kw)

    def setpoint_command(self, angle_rad: float) -> Command:
        return Command(Cmd.SETPOINT, (float(angle_rad),))

    def set_setpoint(self, angle_rad: float, **kw: Any) -> Ack:
        return self.call(self.setpoint_command(angle_rad), **kw)

    def torque_command(self, torque_nm: float) -> Command:
        return Command(Cmd.TORQUE, (float(torque_nm),))

    def set_torque(self, torque_nm: float, **kw: Any) -> Ack:
        return self.call(self.torque_command(torque_nm), **kw)

    def plan_command(
        self,
        plan: Plan,
        controller: str,
        gains: dict[str, Any] | None = None,
        run_id: str | None = None,
        meta: dict[str, Any] | None = None,
        joint: int | None = None,
    ) -> Command:
        """Run a plan live on a joint of the rig (its index; None: the first); its metadata (run id,
        plan, controller) goes with it for the recorder. A path naming the joints it drives runs on
        them (its run is `joint`'s if given and driven, else its first's)."""
        check_plan_controller(plan, controller, live=True)
        prog, joint = self._placed(plan, joint)
        self._index(controller)  # ValueError for one this loop does not run
        recorded = controller_of(plan, controller)  # "off" for a plan that drives the valves itself
        resolve(recorded, gains if runs_controller(plan) else None)  # ValueError naming the field
        payload = np.concatenate([prog, self._gains_payload(controller, gains)])
        doc = {
            "run_id": run_id or new_run_id(),
            "kind": "plan",
            "plan": plan.model_dump(mode="json"),
            "plan_kind": plan.kind,
            "controller": recorded,  # the gains: the loop enters what it runs in its runs table
            **(meta or {}),
        }
        return Command(Cmd.PLAN, (self._index(controller),), payload, json.dumps(doc), joint)

    def _placed(self, plan: Plan, given: int | None) -> tuple[np.ndarray, int]:
        """The plan's program on this rig and the joint its run is of; ValueError naming the field
        when a joint it drives is not the rig's, or its reference leaves a joint's limits."""
        joint = given if given is not None else 0
        if not isinstance(plan, PathPlan):
            limit_rad = self.joint_limit_rad(joint)  # this joint's (the loop refuses beyond it too)
            problem = plan.limits_error(limit_rad, "this rig's joint limits") if limit_rad is not None else None
            if problem is not None:
                raise ValueError(f"plan.{problem[0]}: {problem[1]}")
            return plan.program(), joint
        driven = []
        for k, name in enumerate(plan.joints):
            try:
                driven.append(self.seg.joint_index(name))
            except shm.SegmentError as exc:
                raise ValueError(f"plan.joints.{k}: {str(exc).removeprefix('joint: ')}") from None
        driven = driven or [joint]
        if given is not None and given not in driven:
            raise ValueError(f"joint: the path drives {', '.join(self.seg.joints[j] for j in driven)}, "
                             f"not {self.seg.joints[given]}")  # fmt: skip
        joint = joint if given is not None else driven[0]
        prog = plan.program(driven)
        for c, j in enumerate(driven):
            limit = self.joint_limit_rad(j)
            extent = path_extent_rad(prog, c)
            if limit is not None and extent > limit:
                name = self.seg.joints[j] or "the joint"
                raise ValueError(f"plan.waypoints: {name}'s angle reaches ±{extent:.4g} rad; it must stay "
                                 f"within ±{limit:.4g} rad (this rig's joint limits)")  # fmt: skip
        return prog, joint

    def joint_limit_rad(self, joint: int = 0) -> float | None:
        """A joint's angle limit as the loop holds it (its limits less the margin); None before it says."""
        if joint == 0:
            limit = self.seg.info.get("angle_limit_rad")
            return float(limit) if limit is not None else None
        value = self.seg.read_joint_states()[joint]["angle_limit_rad"]
        return value if value > 0.0 else None

    def start_plan(
        self,
        plan: Plan,
        controller: str,
        gains: dict[str, Any] | None = None,
        run_id: str | None = None,
        meta: dict[str, Any] | None = None,
        **kw: Any,
    ) -> Ack:
        return self.call(self.plan_command(plan, controller, gains, run_id, meta), **kw)

    def abort_plan(self, **kw: Any) -> Ack:
        return self.call(Command(Cmd.ABORT), **kw)

    def load_command(self, load_kg: float) -> Command:
        return Command(Cmd.LOAD, (float(load_kg),))

    def attach_load(self, load_kg: float, **kw: Any) -> Ack:
        return self.call(self.load_command(load_kg), **kw)

    def plant_command(self, T_C: float | None = None, hysteresis: float | None = None) -> Command:
        return Command(Cmd.PLANT, (math.nan if T_C is None else T_C, math.nan if hysteresis is None else hysteresis))

    def set_plant(self, T_C: float | None = None, hysteresis: float | None = None, **kw: Any) -> Ack:
        return self.call(self.plant_command(T_C, hysteresis), **kw)

    def model_command(self, model: JointParams, calibration: str | None = None) -> Command:
        """Put a controller-side model in force (a calibration profile's, named by its id)."""
        return Command(Cmd.MODEL, (), None, json.dumps({"model": model.model_dump(), "calibration": calibration}))

    def set_model(self, model: JointParams, calibration: str | None = None, **kw: Any) -> Ack:
        return self.call(self.model_command(model, calibration), **kw)

    def model_in_force(self, joint: int = 0) -> tuple[JointParams, str | None]:
        """The controller-side model a joint's controller runs on now (the first joint's by default),
        and the calibration profile it came from."""
        doc = self.seg.model_doc(joint)
        return JointParams.model_validate(doc["model"]), doc["calibration"]

    def estop(self, **kw: Any) -> Ack:
        return self.call(Command(Cmd.ESTOP), **kw)

    def reset(self, **kw: Any) -> Ack:
        return self.call(Command(Cmd.RESET), **kw)

    def record(self, on: bool, run_id: str | None = None, meta: dict[str, Any] | None = None, **kw: Any) -> Ack:
        """Start (on) or stop free recording; the recorder writes it as a run of kind 'free'."""
        doc = {"run_id": run_id or new_run_id(), "kind": "free", **(meta or {})} if on else {}
        return self.call(Command(Cmd.RECORD, (1.0 if on else 0.0,), None, json.dumps(doc) if on else ""), **kw)
