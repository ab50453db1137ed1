"""Figures the README quotes from deterministic commands are what those commands print.

`softarm tune` searches with a fixed seed (same seed, same gains): the paragraph under
"Auto-tuning" quotes its counts and worst-case metrics, read here from the README itself and
compared with the command's --json.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from backend.cli import main
from tests.readme import README

pytestmark = [pytest.mark.slow, pytest.mark.serial]  # 20 s of both cores: alone, after the others


def _quoted() -> dict[str, float]:
    text = " ".join(README.read_text(encoding="utf-8").split())
    m = re.search(r"`softarm tune --controller pi-mbpi --plan step`.*?: (\d+) rejected by the analysis, (\d+) "
                  r"simulated \((\d+) runs\); worst-case IAE ([\d.]+) rad·s against ([\d.]+) for the preset and "
                  r"([\d.]+) for the paper's gains, overshoot ([\d.]+) % against ([\d.]+) % and ([\d.]+) %",
                  text)  # fmt: skip
    assert m is not None, "the README's tune paragraph changed its form: update this test with it"
    keys = ("rejected", "simulated", "runs", "iae", "iae_preset", "iae_paper", "os", "os_preset", "os_paper")
    return dict(zip(keys, map(float, m.groups()), strict=True))


def test_the_tune_figures_the_readme_quotes_are_what_it_prints(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    quoted = _quoted()
    assert main(["tune", "--controller", "pi-mbpi", "--plan", "step", "--json", "--data-dir", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    worst = out["metrics"]["step"]["worst"]
    preset, paper = (out["presets"][p]["metrics"]["step"]["worst"] for p in ("pi-mbpi", "pi-mbpi-paper"))
    printed = {"rejected": out["rejected_unstable"], "simulated": out["evaluations"], "runs": out["simulations"],
               "iae": round(worst["iae"], 3), "iae_preset": round(preset["iae"], 3),
               "iae_paper": round(paper["iae"], 2), "os": round(worst["overshoot_pct"], 1),
               "os_preset": round(preset["overshoot_pct"], 1), "os_paper": round(paper["overshoot_pct"])}  # fmt: skip
    assert printed == quoted
