"""Identification runs from the catalog: which runs qualify, and their signals."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from app.experiments.catalog import Catalog
from app.experiments.plans import IDENTIFICATION_KINDS
from app.experiments.runfile import read_run
from app.ident.signals import RunSignals

MIN_DP_STD_KGCM2 = 0.05
"""Below this spread of the Δp command a run excites nothing worth fitting."""
MIN_ANGLE_STD_RAD = 0.005
"""Below this spread of the angle (about six encoder steps) the joint barely moved."""


def load_signals(catalog: Catalog, run_id: str) -> RunSignals:
    """A catalogued identification run's signals; ValueError naming the run and what is wrong."""
    entry = catalog.get(run_id)
    if entry is None:
        raise ValueError(f"RUN_ID: no run {run_id!r} in {catalog.root} (`softarm runs list` shows them)")
    if entry.plan_kind not in IDENTIFICATION_KINDS:
        raise ValueError(f"RUN_ID {run_id}: a {entry.plan_kind!r} run; identify fits "
                         f"{', '.join(IDENTIFICATION_KINDS)} runs")  # fmt: skip
    if entry.status == "running":
        raise ValueError(f"RUN_ID {run_id}: still being recorded; wait for it to end")
    path = Path(entry.path)
    try:
        meta, ch = read_run(path)
    except (OSError, KeyError, ValueError) as exc:
        raise ValueError(f"RUN_ID {run_id}: its run file {path} cannot be read ({exc})") from None
    need = ("t_s", "dp_cmd_kgcm2", "p1_kgcm2", "p2_kgcm2", "angle_rad")
    missing = [name for name in need if name not in ch]
    if missing:
        raise ValueError(f"RUN_ID {run_id}: its run file lacks {', '.join(missing)}")
    n = ch["t_s"].size
    torque = ch.get("torque_meas_nm", np.full(n, np.nan))
    short = [name for name in (*need, "torque_meas_nm") if name in ch and ch[name].size != n]
    if short:
        raise ValueError(f"RUN_ID {run_id}: its run file's {', '.join(short)} differ in length from t_s ({n})")
    t, dp, p1, p2, angle = (np.asarray(ch[k], dtype=np.float64) for k in need)
    if n and not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0.0)):
        raise ValueError(f"RUN_ID {run_id}: its run file's t_s is not finite and increasing")
    signals = RunSignals(run_id, meta.plan_kind, dict(meta.plan), t, dp, p1, p2, angle,
                         np.asarray(torque, dtype=np.float64))  # fmt: skip
    check_excitation(signals)
    return signals


def check_excitation(run: RunSignals) -> None:
    """ValueError when a run excited too little to fit (the Δp command or the angle barely moved)."""
    finite = np.all(np.isfinite(run.dp_cmd_kgcm2)) and np.all(np.isfinite(run.angle_rad))
    if run.t_s.size < 200 or not finite:
        raise ValueError(f"RUN_ID {run.run_id}: {run.t_s.size} samples{'' if finite else ' with gaps'}; "
                         "identify needs a complete run of at least 0.1 s")  # fmt: skip
    dp_std = float(np.std(run.dp_cmd_kgcm2))
    angle_std = float(np.std(run.angle_rad))
    if dp_std < MIN_DP_STD_KGCM2:
        raise ValueError(f"RUN_ID {run.run_id}: too little excitation (Δp command spread {dp_std:.3g} kg/cm²; "
                         f"at least {MIN_DP_STD_KGCM2})")  # fmt: skip
    if angle_std < MIN_ANGLE_STD_RAD:
        raise ValueError(f"RUN_ID {run.run_id}: too little excitation (the angle moved {angle_std:.3g} rad rms; "
                         f"at least {MIN_ANGLE_STD_RAD})")  # fmt: skip
