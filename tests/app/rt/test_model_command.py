"""The controller-side model in force: put there by a command (a calibration profile's), published
for the gate and the recorder, refused where changing it under a running law would be unsafe."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.control.layout import N_GAINS, Law, M
from app.experiments.plans import StepPlan
from app.rt.client import ControlClient
from app.rt.commands import REASON_TEXT, Cmd, Reason
from app.rt.loop import ControlLoop
from drivers.params import JointParams

NO_GAINS = np.zeros(2 * N_GAINS)
CALIBRATED = JointParams(A=-20000.0, B=160.0, D=0.12, J=0.0095, T_C=0.2)


def send(loop: ControlLoop, client: ControlClient, cmd) -> object:
    seq = client.send(*cmd)
    loop.run(duration_s=0.005)
    return client.wait(seq, 0.1)


def test_a_model_goes_in_force_and_is_published(rig) -> None:
    loop, client = rig
    assert client.model_in_force() == (JointParams(), None)
    ack = send(loop, client, client.model_command(CALIBRATED, "20261215T000000Z-abcd1234"))
    assert ack.applied
    model, calibration = client.model_in_force()
    assert model == CALIBRATED and calibration == "20261215T000000Z-abcd1234"
    assert loop.m[M.B] == CALIBRATED.B and loop.m[M.J] == CALIBRATED.J  # the compiled tick's vector
    # the PI-MBPI then runs on it: switching is bumpless and the joint follows a set-point
    assert send(loop, client, client.controller_command("pi-mbpi")).applied
    assert send(loop, client, client.setpoint_command(0.3)).applied
    loop.run(duration_s=2.0)
    assert abs(client.latest()["angle_rad"] - 0.3) < 0.02


def test_the_model_cannot_change_under_a_law_that_runs_on_it_nor_during_a_plan(rig) -> None:
    loop, client = rig
    assert send(loop, client, client.controller_command("pi-mbpi")).applied
    ack = send(loop, client, client.model_command(CALIBRATED, "x"))
    assert not ack.applied and ack.reason == REASON_TEXT[Reason.MODEL_IN_USE]
    assert client.model_in_force() == (JointParams(), None)
    assert send(loop, client, client.controller_command("pid-zn")).applied  # PID: the model is not in its tick
    plan = StepPlan(steps=[(0.1, 0.2)], duration_s=1.0)
    assert send(loop, client, client.plan_command(plan, "pid-zn")).applied
    ack = send(loop, client, client.model_command(CALIBRATED, "x"))
    assert not ack.applied and ack.reason == REASON_TEXT[Reason.PLAN_RUNNING]
    loop.run(duration_s=1.1)
    assert send(loop, client, client.model_command(CALIBRATED, "x")).applied
    assert int(client.state()["law"]) == Law.PID


@pytest.mark.parametrize(
    "text",
    [
        "not json",
        json.dumps({"model": {"A": 5.0}}),  # a model out of its physical range
        json.dumps({"model": {"B": float("nan")}}).replace("NaN", "1e400"),
        json.dumps({"model": {}, "calibration": 7}),
        json.dumps({"model": {"r": 0.03}}),  # another rig's geometry: its limits would differ
        json.dumps({"calibration": "x"}),
    ],
)
def test_a_bad_model_is_refused_and_changes_nothing(rig, text: str) -> None:
    loop, client = rig
    before = loop.m.copy()
    ack = send(loop, client, (Cmd.MODEL, (), None, text))
    assert not ack.applied and ack.reason == REASON_TEXT[Reason.INVALID_VALUE]
    assert np.array_equal(loop.m, before) and client.model_in_force() == (JointParams(), None)
