"""The identified model driven by a run's recorded Δp command, against what the run measured.

One implementation for `softarm identify` (its fit %, its PNG) and for a saved profile's
measured-against-model curves (GET /api/calibrations/{id}/fit, the panel's Calibration tab,
`softarm calibrations show --png`): the PCU (eq. 4, with its dead time) feeds the joint
(eq. 3, 5, with Dahl friction), both started from the run's first measured state.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from app.ident.fit import fit_pct
from app.ident.joint import simulate_joint
from app.ident.pcu import simulate_pcu
from app.ident.signals import RunSignals, smooth

if TYPE_CHECKING:
    from app.ident.joint import JointFit
    from app.ident.pcu import PcuFit
    from app.ident.profiles import CalibrationProfile

Vec = npt.NDArray[np.float64]

MODEL_OF = {"angle_rad": "angle_model_rad", "dp_kgcm2": "dp_model_kgcm2"}
"""The channels a fit is judged on (the measured angle and Δp, (p₂ − p₁)/2), and the key of the
model's trace beside each."""


@dataclass(frozen=True)
class IdentifiedModel:
    """The numbers the simulation needs: the PCU (T_C s, K_C, dead time s) and the joint
    (J kg·m², k = A r² N·m/rad, g = B r N·m per kg/cm², C, D, Dahl's F_c N·m and σ N·m/rad)."""

    T_C: float
    K_C: float
    dead_time_s: float
    J: float
    k: float
    g: float
    C: float
    D: float
    fc: float
    sigma: float

    @classmethod
    def of_fits(cls, pcu: PcuFit, joint: JointFit) -> IdentifiedModel:
        """The model a fit has just found."""
        return cls(pcu.T_C.value, pcu.K_C.value, pcu.dead_time_s.value, joint.J.value, joint.k.value,
                   joint.g.value, joint.C.value, joint.D.value, joint.hysteresis.value,
                   joint.hysteresis_stiffness.value)  # fmt: skip

    @classmethod
    def of_profile(cls, profile: CalibrationProfile) -> IdentifiedModel:
        """The model a saved profile holds: eq. 3–5 from its controller-side model, the dead time
        and the friction from its parameters (none there: none in the model)."""
        m = profile.model
        extra: Mapping[str, float] = {k: v.value for k, v in profile.params.items()}
        return cls(m.T_C, m.K_C, extra.get("dead_time_s", 0.0), m.J, m.A * m.r**2, m.B * m.r, m.C, m.D,
                   extra.get("hysteresis", 0.0), extra.get("hysteresis_stiffness", 1.0))  # fmt: skip

    def response(self, run: RunSignals) -> tuple[Vec, Vec]:
        """(Δp, angle) the model predicts for the run's recorded Δp command."""
        dp_hat = simulate_pcu(run.t_s, run.dp_cmd_kgcm2, float(run.dp_meas_kgcm2[0]), self.T_C, self.K_C,
                              self.dead_time_s)  # fmt: skip
        omega0 = float(smooth(run.angle_rad, run.dt_s, 1)[0])
        angle_hat = simulate_joint(np.ascontiguousarray(dp_hat), run.dt_s, float(run.angle_rad[0]), omega0,
                                   self.J + run.added_inertia_kgm2, self.k, self.g, self.C, self.D, self.fc,
                                   self.sigma)  # fmt: skip
        return dp_hat, angle_hat


def curve(run: RunSignals, model: IdentifiedModel, role: str) -> dict[str, Any]:
    """One run measured against the model: its channels, the model's, and the fit % of each."""
    dp_hat, angle_hat = model.response(run)
    c: dict[str, Any] = {"run_id": run.run_id, "role": role, "plan_kind": run.plan_kind,
                         "t_s": run.t_s - run.t_s[0], "angle_rad": run.angle_rad, "angle_model_rad": angle_hat,
                         "dp_kgcm2": run.dp_meas_kgcm2, "dp_model_kgcm2": dp_hat}  # fmt: skip
    c["fit_pct"] = {ch: fit_pct(c[ch], c[model]) for ch, model in MODEL_OF.items()}
    return c


def fit_table(curves: list[dict[str, Any]]) -> dict[str, float | None]:
    """Per channel, the fit % over the runs' samples concatenated (the convention identify reports)."""
    return {ch: fit_pct(np.concatenate([c[ch] for c in curves]), np.concatenate([c[model] for c in curves]))
            for ch, model in MODEL_OF.items()}  # fmt: skip


def decimated(c: dict[str, Any], max_points: int) -> dict[str, Any]:
    """The curve with at most max_points samples per trace (every n-th: a plot's worth), as JSON
    takes it: a value that is not finite (a model that diverged) is None, a gap in a plot."""
    step = max(1, -(-c["t_s"].size // max_points))

    def plain(v: Any) -> Any:
        if isinstance(v, np.ndarray):
            return [float(x) if np.isfinite(x) else None for x in v[::step]]
        if isinstance(v, dict):
            return {k: (x if x is None or np.isfinite(x) else None) for k, x in v.items()}
        return v

    return {k: plain(v) for k, v in c.items()}


def profile_curves(data_root: Path, profile: CalibrationProfile) -> tuple[list[dict[str, Any]], list[str]]:
    """A saved profile's model against each of its runs (fitting, then held out) as recorded now;
    and one line per run that can no longer be drawn (deleted, damaged), naming it and why."""
    from dataclasses import replace

    from app.experiments.catalog import Catalog
    from app.ident.runs import load_signals

    model = IdentifiedModel.of_profile(profile)
    curves: list[dict[str, Any]] = []
    missing: list[str] = []
    with Catalog(data_root) as catalog:
        for role, ids in (("fit", profile.runs), ("validation", profile.validation_runs)):
            for run_id in ids:
                try:
                    run = load_signals(catalog, run_id)
                    run = replace(run, added_inertia_kgm2=profile.added_inertia_kgm2.get(run_id, 0.0))
                    curves.append(curve(run, model, role))
                except (ValueError, ArithmeticError) as exc:  # a run gone, damaged, or too short to filter
                    missing.append(str(exc).splitlines()[0])
    return curves, missing
