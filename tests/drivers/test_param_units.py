"""The joint parameters' units: one table (drivers.params.PARAM_UNITS) that every interface states."""

from __future__ import annotations

import pytest

from app.units import SUFFIX_UNITS, label_of, unit_of
from drivers.params import JointParams
from drivers.sim.params import PlantParams
from drivers.units import PARAM_UNITS


def _suffixed(name: str) -> bool:
    return any(name.endswith(suffix) and len(name) > len(suffix) for suffix, _ in SUFFIX_UNITS)


def test_every_parameter_has_its_unit_in_the_table_or_its_name() -> None:
    missing = [n for n in PlantParams.model_fields if n not in PARAM_UNITS and not _suffixed(n)]
    assert missing == []
    assert set(PARAM_UNITS) <= set(PlantParams.model_fields)  # no entry for a parameter that is not there


@pytest.mark.parametrize("model", [JointParams, PlantParams])
def test_the_schema_and_app_units_state_the_tables_unit(model: type[JointParams]) -> None:
    props = model.model_json_schema()["properties"]
    for name, unit in PARAM_UNITS.items():
        if name in props:
            assert props[name]["x-unit"] == unit, name
        assert unit_of(name) == unit, name
        assert label_of(name)  # a label for people


def test_a_description_that_states_a_unit_states_the_tables() -> None:
    for name, field in PlantParams.model_fields.items():
        unit = PARAM_UNITS.get(name)
        if unit:
            assert unit in (field.description or ""), f"{name}: {field.description!r} does not say {unit}"
