"""app.names: the light list of names and the tables that hold what each name means agree."""

from __future__ import annotations

import pytest

from app.control.gains import PRESETS
from app.experiments.plans import PLAN_CLASSES
from app.names import PLAN_KINDS, PRESET_NAMES, check_names


def test_the_tables_are_keyed_by_the_light_names_in_order() -> None:
    assert tuple(PRESETS) == PRESET_NAMES and tuple(PLAN_CLASSES) == PLAN_KINDS


def test_a_name_in_one_list_and_not_the_other_stops_the_import() -> None:
    with pytest.raises(ImportError, match=r"presets: .*'new-law'"):
        check_names({**PRESETS, "new-law": None}, PRESET_NAMES, "presets")
    with pytest.raises(ImportError, match="plans"):
        check_names(reversed(PLAN_KINDS), PLAN_KINDS, "plans")
