"""The outcome checks: the paper's claims, each tested on the simulator with a verdict.

The paper's numbers come from app.paper.PAPER; the thresholds that turn its words into a test
('a third of the error', 'nearly without lag') are softarm's, named below.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from app.paper import PAPER
from app.report._markdown import deg, num, yes_no
from app.report.derived import Analysis
from app.report.runs import PIDS, POSITION_CONTROLLERS, Runs

TOLERANCE = 0.25
"""A paper number is reproduced when the simulator is within ±25 % of it."""

ERROR_DIVISOR = 3.0
"""'PI-MBPI tracks the sine far better': its max error at most 1/3 of either PID's."""

PID_LAG_MIN_DEG = 10.0
"""'Both PIDs lag the sine': a fitted phase lag above 10°."""

NEARLY_NO_LAG_RATIO = 0.2
"""'Nearly without lag': PI-MBPI's lag under a fifth of the lesser PID lag."""


@dataclass(frozen=True)
class Check:
    """One claim of the paper tested on the simulator."""

    claim: str
    simulator: str
    holds: bool


def _within(value: float | None, paper: float) -> bool:
    return value is not None and abs(value - paper) <= TOLERANCE * paper


def outcome_checks(a: Analysis, runs: Runs) -> list[Check]:
    """The paper's claims, each with the simulator's numbers and a verdict.

    The first three are the headline (outcome_summary reads them), the fourth the same with the
    paper's cascade gains.
    """
    s = {c: runs.met("sine", c) for c in POSITION_CONTROLLERS}
    st = {c: runs.met("step", c) for c in POSITION_CONTROLLERS}
    ld = {c: runs.met("load", c) for c in POSITION_CONTROLLERS}
    e_mb = s["pi-mbpi"]["max_abs_error_rad"]
    e_pid = {c: s[c]["max_abs_error_rad"] for c in PIDS}
    r_mb = st["pi-mbpi"]["rise_time_s"]
    r_pid = {c: st[c]["rise_time_s"] for c in PIDS}
    lag_pid = min(s[c]["phase_lag_deg"] for c in PIDS)
    crit = runs.met("critical-gain", "p-only")
    tt = runs.met("torque-step", "pi-mbpi-paper")["T_T_s"]
    chr_e = math.degrees(e_pid["pid-chr"])
    limit = PAPER.overshoot_max_pct
    return [
        Check(
            "(b) PI-MBPI's max tracking error ≤ 1/3 of either PID's",
            f"pi-mbpi {deg(e_mb)}° vs pid-zn {deg(e_pid['pid-zn'])}°, pid-chr {deg(e_pid['pid-chr'])}° "
            f"(ratios {num(e_mb / e_pid['pid-zn'], 2)}, {num(e_mb / e_pid['pid-chr'], 2)})",
            all(e_mb <= v / ERROR_DIVISOR for v in e_pid.values()),
        ),
        Check(
            "(a) PI-MBPI rises faster than both PIDs",
            f"rise pi-mbpi {num(r_mb)} s vs pid-zn {num(r_pid['pid-zn'])} s, pid-chr {num(r_pid['pid-chr'])} s",
            r_mb is not None and all(v is None or r_mb < v for v in r_pid.values()),
        ),
        Check(
            f"(a) PI-MBPI overshoot < {limit.printed} % (Demand 3)",
            f"{num(st['pi-mbpi']['overshoot_pct'])} %",
            st["pi-mbpi"]["overshoot_pct"] is not None and st["pi-mbpi"]["overshoot_pct"] < limit.value,
        ),
        Check(
            "(a) the same with the paper's cascade gains (pi-mbpi-paper)",
            f"rise {num(st['pi-mbpi-paper']['rise_time_s'])} s, "
            f"overshoot {num(st['pi-mbpi-paper']['overshoot_pct'])} %",
            (st["pi-mbpi-paper"]["overshoot_pct"] or 0.0) < limit.value,
        ),
        Check(
            "(a) PID-CHR smoother but slower than PID-ZN",
            f"rise CHR {num(r_pid['pid-chr'])} s vs ZN {num(r_pid['pid-zn'])} s; overshoot CHR "
            f"{num(st['pid-chr']['overshoot_pct'])} % vs ZN {num(st['pid-zn']['overshoot_pct'])} %",
            (r_pid["pid-chr"] or math.inf) > (r_pid["pid-zn"] or math.inf)
            and st["pid-chr"]["overshoot_pct"] <= st["pid-zn"]["overshoot_pct"],
        ),
        Check(
            f"(b) both PIDs lag the sine (phase lag > {num(PID_LAG_MIN_DEG)}°)",
            f"pid-zn {num(s['pid-zn']['phase_lag_deg'])}°, pid-chr {num(s['pid-chr']['phase_lag_deg'])}°",
            lag_pid > PID_LAG_MIN_DEG,
        ),
        Check(
            f"(b) PID-CHR's error reaches about {PAPER.sine_error_max_chr_deg.printed}° (within ±25 %)",
            f"{num(chr_e)}°",
            _within(chr_e, PAPER.sine_error_max_chr_deg.value),
        ),
        Check(
            "(b) PI-MBPI follows 'nearly without lag' (lag < 1/5 of the lesser PID lag)",
            f"pi-mbpi {num(s['pi-mbpi']['phase_lag_deg'])}°, pi-pi {num(s['pi-pi']['phase_lag_deg'])}°, "
            f"PID ≥ {num(lag_pid)}°",
            abs(s["pi-mbpi"]["phase_lag_deg"]) < NEARLY_NO_LAG_RATIO * lag_pid,
        ),
        Check(
            f"(c) the PID oscillates with the load (overshoot > {limit.printed} %)",
            f"overshoot pid-zn {num(ld['pid-zn']['overshoot_pct'])} %, pid-chr {num(ld['pid-chr']['overshoot_pct'])} %",
            any((ld[c]["overshoot_pct"] or 0.0) > limit.value for c in PIDS),
        ),
        Check(
            "(c) PI-MBPI overshoots more with the load (retuned defaults)",
            f"overshoot (a) {num(st['pi-mbpi']['overshoot_pct'])} % → (c) {num(ld['pi-mbpi']['overshoot_pct'])} %",
            (ld["pi-mbpi"]["overshoot_pct"] or 0.0) > (st["pi-mbpi"]["overshoot_pct"] or 0.0),
        ),
        Check(
            "(c) PI-MBPI overshoots more with the load (paper's gains)",
            f"overshoot (a) {num(st['pi-mbpi-paper']['overshoot_pct'])} % → (c) "
            f"{num(ld['pi-mbpi-paper']['overshoot_pct'])} %",
            (ld["pi-mbpi-paper"]["overshoot_pct"] or 0.0) > (st["pi-mbpi-paper"]["overshoot_pct"] or 0.0),
        ),
        Check(
            f"inner loop T_T ≈ {PAPER.T_T_s.printed} s with K_P,T = {PAPER.Kp_tau.printed}, "
            f"K_I,T = {PAPER.Ki_tau.printed} (within ±25 %)",
            f"{num(tt)} s (retuned: {num(runs.met('torque-step', 'pi-mbpi')['T_T_s'])} s)",
            _within(tt, PAPER.T_T_s.value),
        ),
        Check(
            f"K_crit = {PAPER.K_crit.printed} (within ±25 %)",
            f"simulator {num(crit['K_crit'])}; linear model {num(a.ultimate.K_crit)}",
            _within(crit["K_crit"], PAPER.K_crit.value),
        ),
        Check(
            f"T_crit = {PAPER.T_crit_s.printed} s (within ±25 %)",
            f"simulator {num(crit['T_crit_s'])} s; linear model {num(a.ultimate.T_crit_s)} s",
            _within(crit["T_crit_s"], PAPER.T_crit_s.value),
        ),
        Check(
            f"the linear cascade with the paper's gains is stable (Hurwitz), also with J = {PAPER.J_load.printed}",
            f"stable: {', '.join(f'B={num(b, 4)} J={num(j)}: {yes_no(h.stable)}' for (b, j), h in a.hurwitz.items())}",
            all(h.stable for h in a.hurwitz.values()),
        ),
    ]


def outcome_summary(checks: Sequence[Check]) -> str:
    """One paragraph from the verdicts: the headline (first three checks) and the paper-gain step."""
    headline = all(c.holds for c in checks[:3])
    first = (
        "The headline comparison (PI-MBPI against both PIDs on the sine and on the steps, with Demand 3) "
        + ("reproduces" if headline else "does **not** fully reproduce")
        + " on this simulator with the retuned cascade."
    )
    paper_gains = checks[3]
    second = " With the paper's own cascade gains it " + (
        "also holds." if paper_gains.holds else f"does not: {paper_gains.simulator} (next section)."
    )
    return (
        first
        + second
        + " Where numbers disagree, the plant's friction and PCU model may differ from the testbed's, and the "
        "paper does not state its gains' units (NOTES item 6)."
    )
