"""`python -m app.warm`: what `make test` runs first, so the suite's processes find the machine code cached."""

from __future__ import annotations

from app.experiments import _engine
from app.rt import core, fastloop
from app.warm import warm
from drivers.testbed import link as _link


def test_warming_compiles_the_loop_on_both_drivers_and_the_engine() -> None:
    assert warm() > 0.0
    for dispatcher in (fastloop.run_sim, fastloop.run_link, core.rt_tick, _link.link_poll, _engine.simulate,
                       _engine.simulate_rig):  # fmt: skip
        assert dispatcher.signatures, dispatcher  # compiled (or loaded) in this process
    sizes = {len(sig[3]) for sig in fastloop.run_sim.signatures}  # its plants' tuple: one per joint
    assert {1, 2} <= sizes  # the one-joint testbed and a rig of two
