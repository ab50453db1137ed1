"""The tables `softarm tune` prints: the tuned gains beside the presets', the worst case of each
metric per plan, the verdict on each demand, and what the search cost."""

from __future__ import annotations

from rich import box
from rich.console import Console
from rich.table import Table

from app.report.tables import fmt
from app.studies.tune import Scorecard, TuneResult, gain_units

# Columns of the metrics tables: metric, heading with its unit, scale to the shown unit. ITAE
# replaces IAE when it is the objective, so the step table fits 80 columns.
_COLUMNS: tuple[tuple[str, str, float], ...] = (
    ("iae", "IAE (rad·s)", 1.0),
    ("itae", "ITAE (rad·s²)", 1.0),
    ("max_abs_error_rad", "max err (rad)", 1.0),
    ("overshoot_pct", "overshoot (%)", 1.0),
    ("rise_time_s", "rise (s)", 1.0),
    ("settling_time_s", "settle (s)", 1.0),
    ("saturation_fraction", "Δp sat. (%)", 100.0),
)
_STEP_ONLY = {"overshoot_pct", "rise_time_s", "settling_time_s"}


def _cards(result: TuneResult) -> list[Scorecard]:
    return [result.best, *result.presets]


def _table(title: str) -> Table:
    return Table(title=title, box=box.SIMPLE_HEAD, title_justify="left")


def _number_column(table: Table, heading: str, whole_words: bool = False) -> None:
    """Right-aligned, never cut: a 4-digit number always fits; a long heading folds (or wraps at spaces)."""
    width = max(7, *(len(w) for w in heading.split())) if whole_words else 7
    table.add_column(heading, justify="right", min_width=width, overflow="fold")


def gains_table(result: TuneResult) -> Table:
    """The tuned gains and the presets' values of the same gains, with units."""

    units = gain_units(result.spec.controller)
    table = _table(f"{result.spec.controller} gains: tuned vs presets")
    table.add_column("controller", no_wrap=True)
    for k in result.tuned_gains:
        _number_column(table, f"{k}\n({units[k]})")
    for card in _cards(result):
        table.add_row(card.name, *(fmt(card.gains.get(k)) for k in result.tuned_gains))
    return table


def metrics_tables(result: TuneResult) -> list[Table]:
    """Per plan, the worst case over the scenarios of each metric, with units."""
    tables = []
    for plan in result.spec.plans:
        kind = str(plan["kind"])
        n = len(result.best.metrics[kind]["scenarios"])
        spread = f", A and B ×{1 - result.spec.spread:g}–{1 + result.spec.spread:g}" if result.spec.spread else ""
        table = _table(f"{kind}: worst case over {n} scenarios (J 0.0085 and 0.036 kg·m²{spread})")
        table.add_column("controller", no_wrap=True)
        columns = [
            (m, h, f)
            for m, h, f in _COLUMNS
            if (kind == "step" or m not in _STEP_ONLY)
            and (m not in ("iae", "itae") or (m == "itae") == (result.spec.objective == "itae"))
        ]
        for _, heading, _ in columns:
            _number_column(table, heading, whole_words=True)
        for card in _cards(result):
            values = [card.worst(kind, m) for m, _, _ in columns]
            cells = [fmt(None if v is None else v * f) for v, (_, _, f) in zip(values, columns, strict=True)]
            table.add_row(card.name, *cells)
        tables.append(table)
    return tables


def verdict_table(result: TuneResult) -> Table:
    """Score, linear stability and each demand's worst case (✓ where met), one column per controller."""
    cards = _cards(result)
    table = _table(f"tuned vs presets (score: worst-case {result.spec.objective} × demand penalties, lower is better)")
    table.add_column("", no_wrap=True)
    for card in cards:
        _number_column(table, card.name)
    table.add_row("score", *(fmt(c.score) for c in cards))
    table.add_row("stable (linear, every scenario)", *("yes" if c.stable else "NO" for c in cards))
    table.add_row("ζ min (linear)", *(fmt(c.damping_min) for c in cards))
    for i, d in enumerate(result.best.demands):
        checks = [c.demands[i] for c in cards]
        table.add_row(f"{d.demand} (worst)", *(f"{fmt(x.worst)} {'✓' if x.met else '✗'}" for x in checks))
    return table


def summary_text(result: TuneResult) -> str:
    """One line of what the search cost, and where the tuned gains miss a demand."""
    line = (f"{result.evaluations} candidates simulated, {result.rejected_unstable} rejected by the stability "
            f"analysis without simulation, of {result.candidates} ({result.simulations} runs, "
            f"{result.generations} generations) in {result.wall_s:.1f} s")  # fmt: skip
    missed = [f"{d.demand} (worst {fmt(d.worst)} at {d.scenario})" for d in result.best.demands if not d.met]
    if missed:
        line += "; tuned misses " + ", ".join(missed)
    return line + "; '—' = never (did not rise or settle in some scenario) or not applicable"


def print_tune(result: TuneResult, out: Console) -> None:
    """Every table of a tune's result, then its summary line."""
    out.print(gains_table(result))
    for table in metrics_tables(result):
        out.print(table)
    out.print(verdict_table(result))
    out.print(summary_text(result))
