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
    """Compile (or load from the cache) the real-time loop on the simulator and on the testbed's
    link, the headless engine with a plan of each family, and the emulator's plant; seconds taken."""
    t0 = time.perf_counter()
    from app.experiments.plans import RelayPlan, SinePlan, StepPlan, TorqueStepPlan
    from app.experiments.service import run_experiment
    from app.rt.loop import ControlLoop
    from drivers.sim.driver import SimHardware
    from drivers.sim.params import PlantParams
    from drivers.testbed import TestbedHardware
    from drivers.testbed.emulator import warm_up_plant as warm_emulator
    from drivers.testbed.link import warm_up as warm_link

    for hw in (SimHardware(seed=0), TestbedHardware(("127.0.0.1", 9))):
        ControlLoop(hw, name="softarm-warm")._warm_up()  # builds no segment: scratch vectors only
    warm_link()
    warm_emulator(PlantParams())
    for plan, controller in ((StepPlan(duration_s=0.05), "pi-mbpi"), (SinePlan(duration_s=0.05), "pid-zn"),
                             (TorqueStepPlan(duration_s=0.05), "torque"), (RelayPlan(duration_s=0.6, settle_s=0.05),
                                                                            "pid")):  # fmt: skip
        run_experiment(plan, controller, save=False, keep_signals=False)
    return time.perf_counter() - t0


def main() -> int:
    seconds = warm()
    sys.stdout.write(f"softarm: compiled machine code ready in {seconds:.1f} s\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
