"""Compile softarm's machine code once, in one process, before anything else needs it.

numba compiles a function the first time a process calls it and caches the result on disk
(drivers/jit.py). On a fresh machine the test suite's processes would otherwise compile the
same loop, plant and laws side by side on two cores; `make test` and `make run` call this
first. `python -m app.warm` prints how long it took.
"""

from __future__ import annotations

import logging
import sys
import time

log = logging.getLogger(__name__)


def warm() -> float:
    """Compile (or load from the cache) the real-time loop on the simulator (one joint and a rig of
    two: the loop's machine code is typed by the rig's size) and on the testbed's link, the headless
    engine with a plan of each family, alone and on a rig, and the emulator's plant; seconds taken."""
    t0 = time.perf_counter()
    from app.experiments.plans import PathPlan, RelayPlan, SinePlan, StepPlan, TorqueStepPlan
    from app.experiments.service import run_experiment
    from app.rigs.store import load_rig
    from app.rt.joints import JointSpec
    from app.rt.loop import ControlLoop
    from drivers.sim.driver import SimHardware
    from drivers.sim.params import PlantParams
    from drivers.testbed import TestbedHardware
    from drivers.testbed.emulator import warm_up_plant as warm_emulator
    from drivers.testbed.link import warm_up as warm_link

    pair = load_rig("testbed-pair", None)
    rig = [
        JointSpec(j.name, SimHardware(j.plant, stream=k))
        for k, j in zip(pair.noise_streams(), pair.joints, strict=True)
    ]
    for hw in (SimHardware(seed=0), TestbedHardware(("127.0.0.1", 9)), rig):
        ControlLoop(hw, name="softarm-warm")._warm_up()  # builds no segment: scratch vectors only
    warm_link()
    warm_emulator(PlantParams())
    for plan, controller in ((StepPlan(duration_s=0.05), "pi-mbpi"), (SinePlan(duration_s=0.05), "pid-zn"),
                             (TorqueStepPlan(duration_s=0.05), "torque"), (RelayPlan(duration_s=0.6, settle_s=0.05),
                                                                            "pid")):  # fmt: skip
        run_experiment(plan, controller, save=False, keep_signals=False)
    run_experiment(PathPlan(duration_s=0.05, waypoints=[{"t_s": 0.04, "angles_rad": [0.1]}]), "pi-mbpi", save=False,
                   keep_signals=False, rig=pair, joint="second")  # fmt: skip
    return time.perf_counter() - t0


def main() -> int:
    seconds = warm()
    sys.stdout.write(f"softarm: compiled machine code ready in {seconds:.1f} s\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
