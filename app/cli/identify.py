"""`softarm identify RUN_ID...`: the paper's model (eq. 3–5) fitted from a rig's identification runs."""

from __future__ import annotations

import argparse
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from app.cli import common
from app.cli.common import UsageError
from app.units import unit_of


def register(commands: common.Commands) -> None:
    i = commands.add("identify", "fit the model (A, B, C, D, J, T_C, K_C) from identification runs",
                     parents=[common.MODEL, common.JSON, common.DATA_DIR])  # fmt: skip
    i.add_argument("run_ids", nargs="+", metavar="RUN_ID",
                   help="multisine, pcu-steps, static-ladder or open-loop-step runs to fit from")  # fmt: skip
    i.add_argument("--validation", action="append", default=[], metavar="RUN_ID",
                   help="a held-out run the fitted model is judged on (repeatable)")  # fmt: skip
    i.add_argument("--png", default=None, metavar="FILE",
                   help="the plot of measured against model (default: DATA_DIR/identify/<time>.png)")  # fmt: skip
    i.add_argument("--no-png", action="store_true", help="draw no plot")
    i.add_argument("--added-inertia", action="append", default=[], metavar="RUN_ID=KGM2",
                   help="a run made with a known inertia added to the joint (e.g. the 0.8 kg load: "
                        "0.0275 kg·m²); beside a run without, it gives J on a rig without force sensors")  # fmt: skip
    i.add_argument("--save", action="store_true",
                   help="write the result as a calibration profile (DATA_DIR/calibrations/<id>.json)")  # fmt: skip
    i.add_argument("--rig", default="rig", help="the rig's name in the saved profile (letters, digits, . _ -)")
    i.set_defaults(func=cmd_identify)


def _png_path(args: argparse.Namespace, root: Path) -> Path | None:
    if args.no_png:
        return None
    if args.png is not None:
        return common.new_file(args.png, "--png")
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S%fZ")
    return root / "identify" / f"{stamp}.png"


def cmd_identify(args: argparse.Namespace) -> int:
    """Check every run and option first (nothing is written on bad input), then fit, judge, draw."""
    from app.cli.experiment import model_from
    from app.experiments.catalog import CATALOG_FILENAME, Catalog
    from app.ident.identify import identify
    from app.ident.runs import load_signals

    root = common.data_root(args.data_dir)
    both = sorted(set(args.run_ids) & set(args.validation))
    if both:
        raise UsageError(f"--validation: {both[0]} is also a fitting run; a held-out run must be another")
    dup = sorted({r for r in args.run_ids if args.run_ids.count(r) > 1})
    if dup:
        raise UsageError(f"RUN_ID: {dup[0]} given twice")
    if not (root / CATALOG_FILENAME).is_file():
        raise UsageError(f"RUN_ID: no catalog in {root} (record identification runs first, e.g. "
                         "`softarm experiment multisine`)")  # fmt: skip
    model = model_from(args.model)
    if args.save:
        _check_rig(args.rig)
    png = _png_path(args, root)
    added = _added_inertia(args.added_inertia, [*args.run_ids, *args.validation])
    with Catalog(root) as catalog:
        try:
            runs = [load_signals(catalog, r) for r in args.run_ids]
            held_out = [load_signals(catalog, r) for r in args.validation]
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    runs = [replace(r, added_inertia_kgm2=added.get(r.run_id, 0.0)) for r in runs]
    held_out = [replace(r, added_inertia_kgm2=added.get(r.run_id, 0.0)) for r in held_out]
    with common.steps("identify", 4) as step:
        try:
            result = identify(runs, held_out, model=model, progress=step)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    out: dict[str, Any] = result.as_dict()
    out["png"] = str(_draw(result, png)) if png is not None else None
    out["profile_id"] = None
    if args.save:
        from app.ident.profiles import new_profile, save_profile

        try:
            profile = new_profile(out, result.joint_params(model), args.rig)
        except ValueError as exc:  # an identified value outside the model's physical range
            raise UsageError(f"--save: the identified model cannot be a profile ({exc})") from None
        save_profile(root, profile)
        out["profile_id"] = profile.id
    if args.json:
        common.emit_json(out)
    else:
        print_identification(out)
    return 0


def _added_inertia(items: list[str], run_ids: list[str]) -> dict[str, float]:
    """--added-inertia RUN_ID=KGM2: a run of this identification and a finite inertia > 0, ≤ 10 kg·m²."""
    out: dict[str, float] = {}
    for item in items:
        run_id, sep, text = item.partition("=")
        if not sep or run_id not in run_ids:
            raise UsageError(
                f"--added-inertia: RUN_ID=KGM2 with RUN_ID one of this identification's runs (got {item!r})"
            )
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not 0.0 < value <= 10.0:  # NaN fails too
            raise UsageError(f"--added-inertia {run_id}: an inertia in kg·m², > 0 and ≤ 10 (got {text!r})")
        out[run_id] = value
    return out


def _check_rig(name: str) -> None:
    from app.ident.profiles import check_rig

    try:
        check_rig(name)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _draw(result: Any, png: Path) -> Path:
    from app.ident.plot import write_png

    return write_png(result.curves, result.static.as_dict() if result.static else None, png)


def print_identification(out: dict[str, Any]) -> None:
    """identify's object as a table, the fits, the static map, the warnings (also softarm calibrate's)."""
    from rich.table import Table

    table = Table(title="identified model (eq. 3–5)")
    for col in ("parameter", "value", "std. error", "95 % interval", "unit"):
        table.add_column(col, justify="left" if col in ("parameter", "unit") else "right")
    for name, p in out["params"].items():
        se = p["stderr"]
        ci = p["ci95"]
        table.add_row(name, f"{p['value']:.5g}", "—" if se is None else f"{se:.2g}",
                      "—" if ci is None else f"{ci[0]:.5g} … {ci[1]:.5g}", unit_of(name))  # fmt: skip
    console = common.console()
    console.print(table)
    fits = ", ".join(f"{k} {v:.1f} %" for k, v in out["fit_pct"].items() if v is not None)
    console.print(f"fit (NRMSE) on {', '.join(out['runs'])}: {fits}")
    if out["validation_fit_pct"]:
        val = ", ".join(f"{k} {v:.1f} %" for k, v in out["validation_fit_pct"].items() if v is not None)
        console.print(f"validation on {', '.join(out['validation_runs'])}: {val}")
    if out["static_map"]:
        s = out["static_map"]
        console.print(f"static map: K_J {s['K_J_rad_per_kgcm2']:.4f} rad per kg/cm², hysteresis "
                      f"{s['hysteresis_rad'] or 0:.4f} rad")  # fmt: skip
    for w in out["warnings"]:
        console.print(f"warning: {w}")
    if out.get("png"):
        console.print(f"plot: {out['png']}")
    if out.get("profile_id"):
        console.print(f"calibration profile: {out['profile_id']} (softarm calibrations show {out['profile_id']})")
