"""A rig of uncoupled joints in the one compiled engine: each joint's run is, bit for bit, the run it
gives alone (its own vectors, its own noise stream), for every law and plan; the first joint's is
the one-joint run softarm has always given."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app.experiments.plans import LoadPlan, OpenLoopStepPlan, SinePlan, StepPlan, TorqueStepPlan
from app.experiments.runner import RigJointRun, joint_rng, simulate_plan, simulate_rig_plan
from app.rigs.store import load_rig

PLANS = [StepPlan(duration_s=0.6), SinePlan(duration_s=0.6), LoadPlan(duration_s=0.6),
         TorqueStepPlan(duration_s=0.4), OpenLoopStepPlan(duration_s=0.4)]  # fmt: skip
LAWS = ["pid-zn", "pi-mbpi", "pi-mbpi-adaptive", "pi-pi", "off"]


def _joints(target: str) -> list[RigJointRun]:
    rig = load_rig("testbed-pair", None)
    return [RigJointRun(j.name, j.plant, j.controller_model(), j.name == target, i) for i, j in enumerate(rig.joints)]


def _runs(plan: object, law: str) -> bool:
    try:
        simulate_plan(plan, law, duration_s=0.01)  # type: ignore[arg-type]
    except ValueError:  # a plan this law cannot run (a torque step without a torque loop)
        return False
    return True


@pytest.mark.parametrize("plan", PLANS, ids=lambda p: p.kind)
def test_each_joint_of_a_rig_runs_bit_for_bit_as_alone(plan: object) -> None:
    for law in LAWS:
        if not _runs(plan, law):
            continue
        for seed in (0, 7):
            for target in ("first", "second"):
                joints = _joints(target)
                together = simulate_rig_plan(plan, joints, law, seed=seed)  # type: ignore[arg-type]
                for jr, run in zip(joints, together, strict=True):
                    alone = simulate_rig_plan(plan, [jr], law, seed=seed)[0]  # type: ignore[arg-type]
                    assert np.array_equal(run.data, alone.data, equal_nan=True), (plan, law, seed, target, jr.name)


def test_the_first_joint_is_the_one_joint_run_and_the_second_differs() -> None:
    plan = StepPlan(duration_s=1.0)
    joints = _joints("first")
    first, second = simulate_rig_plan(plan, joints, "pi-mbpi", seed=3)
    legacy = simulate_plan(plan, "pi-mbpi", plant=joints[0].plant, model=joints[0].model, seed=3)
    assert np.array_equal(first.data, legacy.data, equal_nan=True)
    # the second holds its rest angle (no step) on its own, heavier joint
    assert np.max(np.abs(first.channels()["reference_rad"])) > 0.1
    assert np.all(second.channels()["reference_rad"] == 0.0)
    moved = simulate_rig_plan(plan, [replace(joints[1], targeted=True)], "pi-mbpi", seed=3)[0]
    assert (
        moved.channels()["inertia_kgm2"][0] == pytest.approx(joints[1].plant.J) != first.channels()["inertia_kgm2"][0]
    )


def test_each_joint_draws_its_own_noise_stream() -> None:
    a, b = joint_rng(5, 0), joint_rng(5, 1)
    assert np.array_equal(a.standard_normal(4), np.random.default_rng(5).standard_normal(4))
    assert not np.array_equal(joint_rng(5, 0).standard_normal(4), b.standard_normal(4))
