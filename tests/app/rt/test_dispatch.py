"""The loop's mailbox rules: what it takes while tripped, what while a plan runs, what never."""

from __future__ import annotations

from app.experiments.plans import StepPlan
from app.rt.client import Command, ControlClient
from app.rt.commands import REASON_TEXT, Cmd, Reason
from app.rt.loop import ControlLoop


def _send(loop: ControlLoop, client: ControlClient, cmd: Command) -> str | None:
    """The command's refusal (None: applied), after the loop has run a few ticks."""
    seq = client.send(*cmd)
    loop.run(duration_s=0.005)
    ack = client.wait(seq, 0.1)
    return None if ack.applied else ack.reason


def test_while_tripped_only_what_moves_nothing_is_taken(rig: tuple[ControlLoop, ControlClient]) -> None:
    loop, client = rig
    assert _send(loop, client, Command(Cmd.ESTOP)) is None
    for cmd in (client.controller_command("pi-mbpi"), client.setpoint_command(0.1),
                client.plan_command(StepPlan(duration_s=0.5), "pid-zn")):  # fmt: skip
        refusal = _send(loop, client, cmd)
        assert refusal is not None and refusal.startswith(REASON_TEXT[Reason.TRIPPED] + " (estop")  # names the trip
    assert _send(loop, client, client.gains_command("pid-zn", {"Kp": 0.3})) is None  # gains move nothing
    assert _send(loop, client, Command(Cmd.ESTOP)) is None  # an e-stop is never refused
    assert _send(loop, client, Command(Cmd.RESET)) is None
    assert _send(loop, client, client.controller_command("pi-mbpi")) is None


def test_while_a_plan_runs_only_the_safe_side_is_taken(rig: tuple[ControlLoop, ControlClient]) -> None:
    loop, client = rig
    assert _send(loop, client, client.plan_command(StepPlan(duration_s=2.0), "pid-zn")) is None
    running = REASON_TEXT[Reason.PLAN_RUNNING]
    assert _send(loop, client, client.setpoint_command(0.1)) == running
    assert _send(loop, client, client.gains_command("pid-zn", {"Kp": 0.3})) == running
    assert _send(loop, client, client.plan_command(StepPlan(duration_s=0.5), "pid-zn")) == running
    assert _send(loop, client, Command(Cmd.ABORT)) is None
    assert _send(loop, client, Command(Cmd.ABORT)) == REASON_TEXT[Reason.NO_PLAN]


def test_a_kind_or_preset_the_loop_does_not_know_is_unknown_in_every_state(
    rig: tuple[ControlLoop, ControlClient],
) -> None:
    loop, client = rig
    unknown = REASON_TEXT[Reason.UNKNOWN_COMMAND]
    assert _send(loop, client, Command(99)) == unknown  # type: ignore[arg-type]
    assert _send(loop, client, Command(Cmd.ESTOP)) is None
    assert _send(loop, client, Command(99)) == unknown  # type: ignore[arg-type]
    assert _send(loop, client, Command(Cmd.CONTROLLER, (99.0,))) == REASON_TEXT[Reason.UNKNOWN_CONTROLLER]
