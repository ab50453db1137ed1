"""Tests of backend.gate's verdict: what the stability gate lets through without force."""

from __future__ import annotations

from typing import Any

import pytest

import backend.gate
from app.control.gains import resolve
from drivers.params import JointParams


def test_an_empty_analysis_is_no_verdict_for_any_law_but_off(monkeypatch: pytest.MonkeyPatch) -> None:
    """A law the analysis has nothing for must not reach the loop unjudged (torque mode once did)."""
    monkeypatch.setattr(backend.gate, "stability_of", lambda law, gains, p: {})
    for mode in ("torque", "pid", "pi-mbpi", "p-only"):
        verdict, why = backend.gate._verdict(mode, resolve(mode)[1].model_dump(), JointParams())
        assert verdict is None and why, mode
    assert backend.gate._verdict("off", {}, JointParams()) == (None, "")


def test_torque_gains_get_a_verdict() -> None:
    def judged(**gains: Any) -> Any:
        return backend.gate._verdict("torque", resolve("torque", gains)[1].model_dump(), JointParams())

    verdict, why = judged()
    assert verdict is not None and verdict.stable and not why
    verdict, why = judged(Tv=1e-4)
    assert verdict is not None and not verdict.stable and verdict.sampled is not None
