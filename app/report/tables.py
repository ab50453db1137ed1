"""Terminal tables (rich) for the CLI's non-JSON output.

Each takes the console to print on (the CLI's stdout by default). Run ids are never cut, so an
id can be copied from any terminal width.
"""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.measure import Measurement
from rich.table import Table


def fmt(value: Any, digits: int = 4) -> str:
    """A number to `digits` significant figures; None as an em dash."""
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def metric_rows(metrics: dict[str, Any]) -> list[tuple[str, str]]:
    """(name, value) of every scalar metric, and of each number of a named group of them
    (the Ziegler–Nichols gains `zn_gains`, `zn_pid`, `zn_pi`: "zn_gains Kp"); per-step lists are left out."""
    rows: list[tuple[str, str]] = []
    for key, value in metrics.items():
        if isinstance(value, dict):
            rows += [(f"{key} {k}", fmt(v)) for k, v in value.items() if not isinstance(v, list | dict)]
        elif not isinstance(value, list):
            rows.append((key, fmt(value)))
    return rows


def print_metrics(summary: dict[str, Any], console: Console | None = None) -> None:
    """A run's headline: id, controller, plan, every scalar metric and the gains a run proposes."""
    console = console or Console()
    title = f"run {summary['run_id']}  ({summary['controller']}, {summary['plan']['kind']})"
    joints: dict[str, dict[str, Any]] = summary["metrics"].get("joints") or {}
    if joints:  # a rig's run: a column per joint, the plan's target marked
        title += f"\non {summary.get('rig')}, joint {summary.get('joint')} (*); the others hold"
    table = Table(title=title)
    table.add_column("metric", no_wrap=True)
    if not joints:
        table.add_column("value", justify="right", no_wrap=True)
        for key, value in metric_rows(summary["metrics"]):
            table.add_row(key, value)
    else:
        for name in joints:
            table.add_column(f"{name} *" if name == summary.get("joint") else name, justify="right", no_wrap=True)
        columns = [dict(metric_rows({k: v for k, v in m.items() if k != "joints"})) for m in joints.values()]
        for key in columns[0]:
            table.add_row(key, *(c.get(key, "—") for c in columns))
    blank = [""] * max(0, len(joints) - 1)
    table.add_row("wall_s", fmt(summary["wall_s"]), *blank)
    table.add_row("realtime_factor", fmt(summary["realtime_factor"]), *blank)
    console.print(table)
    if summary.get("path"):
        console.print(f"saved to {summary['path']}", soft_wrap=True)


def print_analysis(result: dict[str, Any], console: Console | None = None) -> None:
    """Model numbers, the stability verdict and the tuning rules."""
    console = console or Console()
    table = Table(title=f"analysis of {result['controller']} ({result['law']})")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for key in (
        "T_J_s",
        "zeta",
        "K_J",
        "T_L_s",
        "T_A_s",
        "TL_over_TA",
        "controllability",
        "stable",
        "damping_min",
        "gain_margin",
        "phase_margin_deg",
    ):
        if key in result:
            table.add_row(key, fmt(result[key]))
    if "char_poly" in result:
        table.add_row("char_poly", ", ".join(fmt(c) for c in result["char_poly"]))
        table.add_row("hurwitz_minors", ", ".join(fmt(h) for h in result["hurwitz_minors"]))
    if "poles" in result:
        table.add_row("poles", ", ".join(f"{re:.3g}{im:+.3g}j" for re, im in result["poles"]))
    console.print(table)
    rules = Table(title="tuning rules")
    for col in ("rule", "Kp", "Ki", "Kd", "source"):
        rules.add_column(col)
    for name, r in result["tuning"].items():
        rules.add_row(name, fmt(r["Kp"]), fmt(r["Ki"]), fmt(r["Kd"]), r["source"])
    console.print(rules)


RUN_COLUMNS: tuple[tuple[str, str], ...] = (
    ("rise_time_s", "rise (s)"),
    ("overshoot_pct", "overshoot (%)"),
    ("max_abs_error_rad", "max error (rad)"),
    ("phase_lag_deg", "phase lag (°)"),
)


def print_runs(rows: list[dict[str, Any]], console: Console | None = None) -> None:
    """The runs, one line each, every cell whole: a narrower terminal wraps the line rather than
    the table cutting a run id (so that any id can be copied), as `docker ps` does."""
    console = console or Console()
    table = Table(box=None, header_style="bold", pad_edge=False)
    for col in ("run_id", "plan", "controller", "status"):
        table.add_column(col, no_wrap=True)
    for _, heading in RUN_COLUMNS:
        table.add_column(heading, justify="right", no_wrap=True)
    for r in rows:
        m = r["metrics"]
        table.add_row(r["run_id"], r["plan_kind"], r["controller"], r["status"],
                      *(fmt(m.get(key)) for key, _ in RUN_COLUMNS))  # fmt: skip
    natural = Measurement.get(console, console.options.update_width(10_000), table).maximum
    terminal = console.width
    console.width = max(natural, terminal)  # never shrink a column; the terminal wraps a long line
    try:
        console.print(table, crop=False)
    finally:
        console.width = terminal


def print_bench_loop_joints(runs: list[dict[str, Any]], console: Console | None = None) -> None:
    """The loop's cost per joint: a run per rig size, each beside its own bare loop (same process,
    same real-time settings, just before it)."""
    first = runs[0]
    table = Table(title=f"real-time loop per rig size, {first['driver']} driver, {first['controller']}, "
                        f"{first['ticks']} ticks each")  # fmt: skip
    for col in ("joints", "compute p50 / p99 / p99.9 / max µs", "lateness p99.9 / max µs",
                "bare loop p99.9 / max µs", "overruns", "missed outer", "trip"):  # fmt: skip
        table.add_column(col, justify="right")
    for r in runs:
        c, late, bare = r["compute_us"], r["lateness_us"], r["bare_loop_lateness_us"]
        table.add_row(str(r["joints"]), f"{c['p50']:.1f} / {c['p99']:.1f} / {c['p999']:.1f} / {c['max']:.1f}",
                      f"{late['p999']:.1f} / {late['max']:.1f}", f"{bare['p999']:.1f} / {bare['max']:.1f}",
                      str(r["overruns"]), str(r["missed_outer"]), r.get("trip") or "none")  # fmt: skip
    (console or Console()).print(table)


def print_bench_loop(r: dict[str, Any], console: Console | None = None) -> None:
    """The loop benchmark's figures against the targets."""
    late, pub = r["lateness_us"], r["publish_us"]
    table = Table(title=f"real-time loop, {r['driver']} driver, {r['ticks']} ticks, {r['readers']} readers")
    table.add_column("figure")
    table.add_column("value", justify="right")
    table.add_column("target", justify="right")
    table.add_row("wake-up lateness p50 / p99 µs", f"{late['p50']:.1f} / {late['p99']:.1f}", "")
    table.add_row("wake-up lateness p99.9 µs", f"{late['p999']:.1f}", "≤ 50")
    table.add_row("wake-up lateness max µs", f"{late['max']:.1f}", "≤ 1000")
    bare = r["bare_loop_lateness_us"]
    table.add_row(
        "bare loop (no work) p99 / p99.9 / max µs", f"{bare['p99']:.1f} / {bare['p999']:.1f} / {bare['max']:.1f}", ""
    )
    table.add_row("overruns", str(r["overruns"]), "0")
    table.add_row("missed outer ticks", str(r["missed_outer"]), "0")
    if r.get("loop_probe_us"):
        pr = r["loop_probe_us"]
        table.add_row("bare wake-up on the loop's CPU, same run: max µs; a period late (÷ 10)",
                      f"{pr['max']:.0f}; {pr['late_over_period']:.0f} ({pr['late_over_period'] / 10:.0f})",
                      "the machine's")  # fmt: skip
    table.add_row("publish p50 / p99 µs", f"{pub['p50']:.2f} / {pub['p99']:.2f}", "p99 ≤ 5")
    if "roundtrip_us" in r:
        rt = r["roundtrip_us"]
        table.add_row("link round trip p50 / p99 / max µs", f"{rt['p50']:.0f} / {rt['p99']:.0f} / {rt['max']:.0f}",
                      "p99 ≤ 250, max ≤ 5000")  # fmt: skip
    device = r.get("device")
    if device is not None and device["emulated"]:
        table.add_row("device: longest gap between commands ms", f"{device['cmd_gap_max_ms']:.2f}", "< 20")
        table.add_row("device: gaps ≥ 5 / ≥ 20 ms", f"{device['cmd_gaps_5ms']} / {device['cmd_gaps_20ms']}", "— / 0")
        table.add_row("device: command timeouts (safe state)", str(device["cmd_timeouts"]), "0")
        table.add_row("device: longest wait of a command for the device ms", f"{device['service_late_max_ms']:.2f}", "")
        if "probe_us" in device:
            pr = device["probe_us"]
            table.add_row("bare wake-up on the device's CPUs p99 / max µs", f"{pr['p99']:.0f} / {pr['max']:.0f}",
                          "the machine's")  # fmt: skip
    elif device is not None:
        table.add_row("device's own figures", "not reported (not the emulator)", "")
    table.add_row("trip", r.get("trip") or "none", "none")
    rt_flags = ", ".join(k for k, v in r["realtime"].items() if v) or "none"
    table.add_row("real-time settings granted", f"{rt_flags} (spin {r.get('spin_us', 0):g} µs)", "")
    (console or Console()).print(table)
