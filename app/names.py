"""The names the interfaces take (presets, plans, drivers) and the run-length range, light to import.

The command line builds its options from these when it starts, so `softarm --help` and a usage
error load neither numpy nor pydantic. The tables that say what each name means
(`app.control.gains.PRESETS`, `app.experiments.plans.PLAN_CLASSES`, `app.rt.control_main`'s
drivers) are keyed by these and check at import that they agree (`check_names`): a name added
in one place and not the other stops the import, it cannot drift.
"""

from __future__ import annotations

from collections.abc import Iterable

PRESET_NAMES: tuple[str, ...] = (
    "off",
    "pid-zn",
    "pid-chr",
    "pid",
    "pi-mbpi",
    "pi-mbpi-adaptive",
    "pi-pi",
    "pi-mbpi-paper",
    "pi-pi-paper",
    "torque",
    "p-only",
)
"""The named controllers, in the order the interfaces list them (app.control.gains.PRESETS)."""

TUNED_PRESETS: tuple[str, ...] = ("pi-mbpi", "pi-mbpi-adaptive", "pi-pi", "pid")
"""The presets `softarm tune` searches (those with `tuned_against` in app.control.gains.PRESETS),
in the order `tune` lists them."""

PLAN_KINDS: tuple[str, ...] = (
    "step",
    "sine",
    "load",
    "torque-step",
    "open-loop-step",
    "critical-gain",
    "relay",
    "pcu-steps",
    "multisine",
    "static-ladder",
    "path",
)
"""The plans' kinds, in the order the interfaces list them (app.experiments.plans.PLAN_CLASSES)."""

DRIVERS: tuple[str, ...] = ("sim", "mock", "testbed")
"""The control process's drivers (app.rt.control_main.make_driver)."""

MIN_DURATION_S = 0.005
"""The shortest run: one tick of the 200 Hz outer loop."""
MAX_DURATION_S = 3600.0
"""The longest run a plan may ask for (an hour at 2 kHz: 7.2 M samples)."""


def check_names(table: Iterable[str], names: tuple[str, ...], what: str, ordered: bool = True) -> None:
    """ImportError unless `table`'s keys are `names` (in order, unless not `ordered`): the light
    list and the table agree."""
    keys = tuple(table)
    if (keys if ordered else sorted(keys)) != (names if ordered else sorted(names)):
        raise ImportError(f"{what}: the table's names {keys} are not app.names' {names}; make them one list")
