"""Calibration profiles: an identified model, versioned, on disk, ready to be put in force.

`<data_dir>/calibrations/<id>.json`, one file per profile, written atomically and never
overwritten. A profile holds the parameters with their uncertainties, the runs it came from,
the fit figures, the softarm version and the rig's name, and the full controller-side model
(JointParams) it puts in force for the PI-MBPI, the stability gate, `analyze` and `tune`.
"""

from __future__ import annotations

import json
import logging
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from app.errors import validation_message
from app.experiments.runfile import RUN_ID_PATTERN, atomic_write_text, current_software_version, new_run_id, utc_now_iso
from drivers.params import JointParams

log = logging.getLogger(__name__)

PROFILE_VERSION = 1
RIG_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"
DEFAULT_RIG = "rig"


class ProfileParam(BaseModel):
    """One identified parameter: value, standard error, 95 % interval."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    value: float
    stderr: float | None = None
    ci95: tuple[float, float] | None = None


class CalibrationProfile(BaseModel):
    """A rig's identified model and where it came from."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    version: int = PROFILE_VERSION
    id: str = Field(pattern=RUN_ID_PATTERN)
    rig: str = Field(DEFAULT_RIG, pattern=RIG_PATTERN, description="The rig's name (letters, digits, . _ -).")
    created_utc: str
    software_version: str = Field(default_factory=current_software_version)
    model: JointParams = Field(description="The controller-side model this profile puts in force.")
    params: dict[str, ProfileParam]
    runs: list[str]
    validation_runs: list[str] = Field(default_factory=list)
    fit_pct: dict[str, float | None] = Field(default_factory=dict)
    validation_fit_pct: dict[str, float | None] | None = None
    warnings: list[str] = Field(default_factory=list)
    static_map: dict[str, Any] | None = None
    joint_source: str = ""
    added_inertia_kgm2: dict[str, float] = Field(
        default_factory=dict, description="The inertia (kg·m²) added to the joint, by run id (a load run for J)."
    )


def check_rig(name: str, option: str = "--rig") -> str:
    """A rig name as profiles hold it; ValueError naming option and what is allowed."""
    import re

    if not re.match(RIG_PATTERN, name):
        raise ValueError(f"{option}: letters, digits, '.', '_' and '-', at most 64, not starting with . _ - "
                         f"(got {name!r})")  # fmt: skip
    return name


def calibrations_dir(data_root: Path) -> Path:
    return data_root / "calibrations"


def new_profile(identified: dict[str, Any], model: JointParams, rig: str = DEFAULT_RIG) -> CalibrationProfile:
    """A profile from `softarm identify`'s answer (Identification.as_dict) and the model it gives."""
    now = datetime.now(UTC)
    keys = ("params", "runs", "validation_runs", "fit_pct", "validation_fit_pct", "warnings", "static_map",
            "joint_source", "added_inertia_kgm2")  # fmt: skip
    try:
        return CalibrationProfile(id=new_run_id(now), rig=rig, created_utc=utc_now_iso(), model=model,
                                  **{k: identified[k] for k in keys if k in identified})  # fmt: skip
    except ValidationError as exc:
        raise ValueError(validation_message(exc)) from None


def save_profile(data_root: Path, profile: CalibrationProfile) -> Path:
    """Write the profile (never over another: ids are unique)."""
    path = calibrations_dir(data_root) / f"{profile.id}.json"
    if path.exists():
        raise ValueError(f"calibration: a profile {profile.id} exists already")
    return atomic_write_text(path, profile.model_dump_json(indent=1) + "\n")


def _read(path: Path) -> CalibrationProfile:
    def refuse(name: str) -> Any:
        raise ValueError(f"{name} is not a number JSON allows")

    doc = json.loads(path.read_text(encoding="utf-8"), parse_constant=refuse)
    return CalibrationProfile.model_validate(doc)


def list_profiles(data_root: Path) -> list[CalibrationProfile]:
    """Every readable profile, newest first; a damaged file is skipped with one log line."""
    folder = calibrations_dir(data_root)
    out: list[CalibrationProfile] = []
    if not folder.is_dir():
        return out
    for path in sorted(folder.glob("*.json")):
        try:
            out.append(_read(path))
        except (OSError, ValueError, UnicodeDecodeError) as exc:  # ValidationError is a ValueError
            log.warning("calibration file %s skipped: %s", path, str(exc).splitlines()[0])
    return sorted(out, key=lambda p: p.created_utc, reverse=True)


def load_profile(data_root: Path, profile_id: str, option: str = "calibration") -> CalibrationProfile:
    """The profile `profile_id`; ValueError naming option and what is wrong."""
    import re

    if not re.match(RUN_ID_PATTERN, profile_id):
        raise ValueError(f"{option}: {profile_id!r} is not a profile id (letters, digits, . _ -)")
    path = calibrations_dir(data_root) / f"{profile_id}.json"
    if not path.is_file():
        raise ValueError(f"{option}: no profile {profile_id!r} in {calibrations_dir(data_root)} "
                         "(`softarm calibrations list` shows them)")  # fmt: skip
    try:
        return _read(path)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{option}: profile {profile_id} cannot be read ({str(exc).splitlines()[0]})") from None


def profile_summary(p: CalibrationProfile) -> dict[str, Any]:
    """What a listing shows of a profile."""
    return {"id": p.id, "rig": p.rig, "created_utc": p.created_utc, "software_version": p.software_version,
            "runs": p.runs, "validation_fit_pct": p.validation_fit_pct, "fit_pct": p.fit_pct,
            "path": str(Path("calibrations") / f"{p.id}.json")}  # fmt: skip
