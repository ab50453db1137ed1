"""A calibration's fit: recorded identification runs in, a saved profile out (the server's sequence
and `softarm identify --save` end here)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from app.experiments.catalog import Catalog
from app.ident.identify import identify
from app.ident.profiles import CalibrationProfile, new_profile, save_profile
from app.ident.runs import load_signals
from drivers.params import JointParams


def fit_and_save(
    data_root: Path, fit_ids: list[str], validation_ids: list[str], model: JointParams, rig: str
) -> tuple[dict[str, Any], CalibrationProfile]:
    """Identify from the runs, judge on the held-out ones, save the profile; (identify's object, profile).

    `model` gives the geometry (r) and, without force sensors, J. ValueError naming what is wrong.
    """
    with Catalog(data_root) as catalog:
        runs = [load_signals(catalog, r) for r in fit_ids]
        held_out = [load_signals(catalog, r) for r in validation_ids]
    result = identify(runs, held_out, model=model)
    out = result.as_dict()
    profile = new_profile(out, result.joint_params(model), rig)
    save_profile(data_root, profile)
    out["profile_id"] = profile.id
    return out, profile
