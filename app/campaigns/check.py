"""A campaign checked offline, as the server checks it: every item's gains through the stability gate.

`softarm queue add --check` asks the server when one answers (its rig's limits, its controllers, the
model in force); with none, this runs the same judgement (app.analysis.gate) on a given model, the
paper's by default, from each preset's own gains.
"""

from __future__ import annotations

from app.analysis.gate import judge
from app.campaigns.model import Campaign
from drivers.params import JointParams


def check_offline(campaign: Campaign, model: JointParams | None = None) -> None:
    """ValueError naming items.N.field if the server would refuse an item's gains (unknown, out of
    range, or unstable by the analysis without `force`) on `model`; nothing when all pass."""
    model = model if model is not None else JointParams()
    for i, item in enumerate(campaign.items):
        if not item.gains:
            continue
        try:
            judged = judge(item.controller, {}, item.gains, model, item.plan)
        except ValueError as exc:
            raise ValueError(f"items.{i}.gains.{exc}") from None
        if judged.refusal is not None and not item.force:
            raise ValueError(f"items.{i}.{judged.refusal}")
