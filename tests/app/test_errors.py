"""Tests of app.errors.json_safe: the one sanitizer of everything the CLI and the server send as JSON."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from app.errors import json_safe


def test_non_finite_numbers_become_null_everywhere() -> None:
    value = {"margin": math.inf, "nested": [{"x": -math.inf}, (math.nan, 1.5)], 3: np.float64("nan")}
    out = json_safe(value)
    assert out == {"margin": None, "nested": [{"x": None}, [None, 1.5]], "3": None}
    json.dumps(out, allow_nan=False)


def test_numpy_paths_and_other_objects_become_json() -> None:
    out = json_safe({"n": np.int64(3), "a": np.array([1.0, np.inf]), "flag": np.bool_(True), "p": Path("/x"),
                     "e": ValueError("bad")})  # fmt: skip
    assert out == {"n": 3, "a": [1.0, None], "flag": True, "p": "/x", "e": "bad"}
    assert type(out["n"]) is int and type(out["flag"]) is bool
    json.dumps(out, allow_nan=False)


def test_plain_values_pass_unchanged() -> None:
    for v in (None, True, 0, "text", 1.25, [1, "a"], {"k": [2.0]}):
        assert json_safe(v) == v
