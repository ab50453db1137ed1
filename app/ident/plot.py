"""The PNG of an identification: each run measured against the identified model, and the static map."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

MAX_RUNS_DRAWN = 4


def write_png(curves: Sequence[Mapping[str, Any]], static: Mapping[str, Any] | None, path: Path) -> Path:
    """Angle and Δp, measured and simulated, per run (at most four; app.ident.response's curves),
    and the static map if any (StaticMap.as_dict's keys)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = curves[:MAX_RUNS_DRAWN]
    rows = max(1, len(curves) + (1 if static else 0))
    fig, axes = plt.subplots(rows, 2, figsize=(11, 2.6 * rows), squeeze=False)
    for row, c in zip(axes, curves, strict=False):
        label = f"{c['run_id']} ({c['role']})"
        row[0].plot(c["t_s"], c["angle_rad"], lw=0.8, label="measured")
        row[0].plot(c["t_s"], c["angle_model_rad"], lw=0.8, ls="--", label="model")
        row[0].set_ylabel("angle, rad")
        row[0].set_title(label, fontsize=9)
        row[1].plot(c["t_s"], c["dp_kgcm2"], lw=0.8, label="measured")
        row[1].plot(c["t_s"], c["dp_model_kgcm2"], lw=0.8, ls="--", label="model (eq. 4)")
        row[1].set_ylabel("Δp, kg/cm²")
        row[0].legend(fontsize=8, loc="upper right")
    if static:
        ax = axes[-1][0]
        ax.plot(static["dp_kgcm2"], static["angle_rad"], "o-", ms=3, lw=0.8)
        ax.set_xlabel("Δp, kg/cm²")
        ax.set_ylabel("settled angle, rad")
        ax.set_title(f"static map: K_J {static['K_J_rad_per_kgcm2']:.3f} rad per kg/cm²", fontsize=9)
        axes[-1][1].axis("off")
    for ax in axes[-1 if not static or not curves else -2]:
        ax.set_xlabel("t, s")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
