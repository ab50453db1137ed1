"""A campaign's results: every item's runs, and each headline metric over its completed repeats.

One implementation for GET /api/queue/campaigns/{id}, the panel's Queue tab and
`softarm report --campaign`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from app.campaigns.store import QueueStore
from app.experiments.catalog import HEADLINE_METRICS, Catalog


def spread(values: list[float]) -> dict[str, float | int | None]:
    """mean, std (sample, ddof 1; None for a single value), min, max and n of finite values."""
    v = np.array([x for x in values if math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"mean": None, "std": None, "min": None, "max": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else None,
            "min": float(v.min()), "max": float(v.max()), "n": int(v.size)}  # fmt: skip


def campaign_summary(store: QueueStore, catalog: Catalog, campaign_id: str) -> dict[str, Any] | None:
    """The summary of campaign `campaign_id` (None if there is none): its items in order, each with
    its entries (every attempt, a re-queued one included) and metric → spread over completed runs."""
    found = store.campaign(campaign_id)
    if found is None:
        return None
    name, campaign = found
    listed = next((c for c in store.campaigns() if c["campaign_id"] == campaign_id), None)
    entries = store.entries(campaign_id=campaign_id)
    items = []
    for i, item in enumerate(campaign.items):
        mine = [e for e in entries if e.item_index == i]
        values: dict[str, list[float]] = {m: [] for m in HEADLINE_METRICS}
        for e in mine:
            run = catalog.get(e.run_id) if e.status == "completed" and e.run_id else None
            if run is None:
                continue
            for m in HEADLINE_METRICS:
                v = run.metrics.get(m)
                if isinstance(v, int | float) and not isinstance(v, bool):
                    values[m].append(float(v))
        items.append({
            "item": i,
            "plan": item.plan.kind,
            "controller": item.controller,
            "repeats": item.repeat,
            "runs": [e.public() for e in sorted(mine, key=lambda e: (e.repeat_index, e.entry_id))],
            "metrics": {m: spread(v) for m, v in values.items() if v},
        })  # fmt: skip
    return {
        "campaign_id": campaign_id,
        "name": name,
        "added_utc": listed["added_utc"] if listed else "",
        "added_by": listed["added_by"] if listed else "",
        "entries": listed["entries"] if listed else {},
        "items": items,
    }
