"""Section "Outcome": the paper's claims checked on the simulator, what disagrees, and a summary."""

from __future__ import annotations

from app.report._markdown import table
from app.report.checks import Check, outcome_summary


def section_outcome(checks: list[Check]) -> str:
    rows = [[c.claim, c.simulator, "holds" if c.holds else "**does not hold**"] for c in checks]
    failing = [c for c in checks if not c.holds]
    disagree = "\n".join(f"- {c.claim}: {c.simulator}." for c in failing) or "- none"
    return "\n\n".join(
        [
            "## Outcome",
            "The paper's two headline claims, then its other observations, checked on this simulator with "
            "the project's default controllers (pi-mbpi, pi-pi: retuned; pid-zn, pid-chr: the paper's gains).",
            table(["claim", "simulator (now)", "verdict"], rows),
            "**Where the simulator disagrees with the paper:**",
            disagree,
            outcome_summary(checks),
        ]
    )
