"""Tests of app.bounds: one reading of a field's range for the loop, the settings, the CLI and the tests."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import BaseModel, Field

from app.bounds import Bounds, field_bounds
from app.cli.common import Number
from app.control.laws import LAWS
from app.control.layout import GAIN_INDEX
from app.errors import UsageError
from app.rt.commands import gain_bounds
from app.settings import Settings, load_settings
from drivers.params import Count, Real


class _Model(BaseModel):
    closed: Real = Field(1.0, ge=0.5, le=2.0)
    open_low: Real = Field(1.0, gt=0.0, le=3.0)
    open_high: Real = Field(1.0, ge=0.0, lt=3.0)
    count: Count = Field(3, ge=1, le=9)
    free: Real = 0.0


def test_a_fields_range_is_read_from_its_constraints() -> None:
    f = _Model.model_fields
    assert field_bounds(f["closed"]) == Bounds(0.5, 2.0)
    assert field_bounds(f["open_low"]) == Bounds(0.0, 3.0, low_open=True)
    assert field_bounds(f["open_high"]) == Bounds(0.0, 3.0, high_open=True)
    assert field_bounds(f["count"]) == Bounds(1, 9, integer=True)
    assert not field_bounds(f["free"]).bounded
    low, high = field_bounds(f["open_low"]).closed()
    assert low == math.nextafter(0.0, 1.0) and high == 3.0
    assert field_bounds(f["count"]).describe() == "an integer from 1 to 9"


def test_the_loops_gain_check_is_the_models_range() -> None:
    lo, hi, strict = gain_bounds()
    for model in (s.gains for s in LAWS.values()):
        for name, field in model.model_fields.items():
            if name == "feedback":
                continue
            b = field_bounds(field)
            i = GAIN_INDEX[name]
            assert (lo[i], hi[i], bool(strict[i])) == (b.low, b.high, b.low_open), name
    assert np.all(np.isfinite(hi[[GAIN_INDEX[k] for k in ("Kp", "Ki_tau", "ratio")]]))


def test_settings_and_cli_options_say_a_range_the_same_way() -> None:
    port = field_bounds(Settings.model_fields["port"])
    with pytest.raises(UsageError) as exc:
        load_settings(port=0)
    assert port.describe() in str(exc.value)
    assert Number(port.low, port.high, integer=True).describe() == port.describe() == "an integer from 1 to 65535"
