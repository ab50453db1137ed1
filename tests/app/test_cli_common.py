"""The CLI's shared pieces: KEY=VALUE, numbers with ranges, the JSON emitter, the plan table, the net."""

from __future__ import annotations

import argparse
import json
import math
import typing
from pathlib import Path

import pytest

from app import cli
from app.cli import common
from app.errors import UsageError
from app.experiments import plans
from app.report.tables import print_metrics, print_runs


@pytest.mark.parametrize(
    ("item", "named"),
    [
        ("Kp=true", "Kp"),
        ("Kp=false", "Kp"),
        ("Kp=null", "Kp"),
        ("Kp=nan", "Kp"),
        ("Kp=NaN", "Kp"),
        ("Kp=inf", "Kp"),
        ("Kp=-Infinity", "Kp"),
        ("Kp=1e400", "Kp"),
        ("steps=[[0.5, NaN]]", "steps"),
        ("steps=[[true, 0.3]]", "steps"),
        ("steps=[[0.5, 1e999]]", "steps"),
        ('waypoints=[{"t_s": NaN, "angles_rad": [0.1]}]', "waypoints"),  # an object's values checked too
        ('waypoints=[{"t_s": 1, "angles_rad": [true]}]', "waypoints"),
        ("Kp", "--set"),
        ("=3", "--set"),
    ],
)
def test_assignments_refuse_what_is_not_a_number(item: str, named: str) -> None:
    with pytest.raises(UsageError, match=named):
        common.parse_assignments([item], "--set")


def test_an_object_where_a_plan_takes_none_is_one_line_naming_the_field(capsys: pytest.CaptureFixture[str]) -> None:
    """Objects are values (a path's waypoints); where a field takes none, the plan's model refuses it."""
    from app.cli import main

    assert main(["experiment", "step", "--set", 'steps={"a": 1}', "--no-save"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("softarm: error: steps") and err.count("\n") == 1, err


def test_assignments_take_numbers_lists_and_text() -> None:
    got = common.parse_assignments(["Kp=0.8", "steps=[[0.2,0.3]]", "name=abc", "n=3"], "--set")
    assert got == {"Kp": 0.8, "steps": [[0.2, 0.3]], "name": "abc", "n": 3}
    with pytest.raises(UsageError, match="twice"):
        common.parse_assignments(["Kp=1", "Kp=2"], "--set")


@pytest.mark.parametrize("text", ["nan", "inf", "-inf", "1e400", "abc", "", "-1", "4294967296", "1.5"])
def test_a_seed_is_an_integer_within_its_range(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match="an integer from 0 to 4294967295"):
        common.SEED(text)
    assert common.SEED("4294967295") == 2**32 - 1


@pytest.mark.parametrize("text", ["nan", "inf", "1e400", "-1e400", "x"])
def test_no_number_option_takes_a_non_finite_value(text: str) -> None:
    for kind in (common.FINITE, common.COUNT, common.WORKERS, common.DURATION, common.Number(0.0, None)):
        with pytest.raises(argparse.ArgumentTypeError):
            kind(text)


NUMERIC_OPTIONS = [
    ("experiment", "--seed"), ("experiment", "--duration"), ("analyze", None), ("control", "--seed"),
    ("control", "--duration"), ("control", "--testbed-timeout-ms"), ("report", "--seed"), ("runs list", "--limit"),
    ("bench sim", "--runs"), ("bench loop", "--seconds"), ("bench loop", "--readers"), ("bench sweep", "--points"),
    ("bench api", "--clients"), ("bench api", "--seconds"), ("sweep", "--random"), ("sweep", "--seed"),
    ("sweep", "--workers"), ("robustness", "--workers"), ("tune", "--budget"), ("tune", "--seed"),
    ("tune", "--spread"), ("tune", "--min-damping"), ("tune", "--workers"),
]  # fmt: skip


@pytest.mark.parametrize(("path", "flag"), [c for c in NUMERIC_OPTIONS if c[1]])
def test_every_numeric_option_says_its_range(path: str, flag: str) -> None:
    text = _help(path.split())
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.strip().startswith(flag))
    block = [lines[start]]
    for ln in lines[start + 1 :]:
        if ln.strip().startswith("-") or not ln.strip():
            break
        block.append(ln)
    said = " ".join(" ".join(block).split())
    assert any(w in said for w in (" from ", "≥", "> ", "≤")), said


def _help(path: list[str]) -> str:
    import contextlib
    import io

    from backend.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main([*path, "--help"]) == 0
    return buf.getvalue()


def test_the_plan_table_is_built_from_the_union() -> None:
    union = typing.get_args(typing.get_args(plans.Plan)[0])
    assert set(plans.PLAN_CLASSES.values()) == set(union)
    assert tuple(plans.PLAN_CLASSES) == plans.PLAN_KINDS
    for kind, cls in plans.PLAN_CLASSES.items():
        assert cls().kind == kind
        assert common.plan_fields(kind) == set(cls.model_fields)  # relay included
    assert "relay" in plans.PLAN_KINDS


def test_json_has_no_nan_and_reports_one_object(capsys: pytest.CaptureFixture[str]) -> None:
    import numpy as np

    common.emit_json({"a": math.nan, "b": [math.inf, 1.5], "c": Path("/x"), "d": np.float64(2.0), "e": (1, 2)})
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    assert json.loads(out) == {"a": None, "b": [None, 1.5], "c": "/x", "d": 2.0, "e": [1, 2]}


def test_an_unexpected_error_is_one_line_and_its_traceback_only_with_v(
    capsys: pytest.CaptureFixture[str],
) -> None:
    def boom(args: argparse.Namespace) -> int:
        raise RuntimeError("the disk\nfell off")

    def group(commands: common.Commands) -> None:
        commands.add("boom", "fails").set_defaults(func=boom)

    def interrupted(args: argparse.Namespace) -> int:
        raise KeyboardInterrupt

    def group2(commands: common.Commands) -> None:
        commands.add("stop", "interrupted").set_defaults(func=interrupted)

    assert cli.main(["boom"], [group]) == 1
    err = capsys.readouterr().err
    assert err.splitlines() == [
        "softarm: internal error: RuntimeError: the disk fell off (run with -v for the traceback)"
    ]
    assert cli.main(["-v", "boom"], [group]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and err.splitlines()[-1].startswith("softarm: internal error:")
    assert cli.main(["stop"], [group2]) == 130
    assert capsys.readouterr().err == ""


def test_a_closed_stdout_ends_quietly(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    def closed(args: argparse.Namespace) -> int:
        raise BrokenPipeError(32, "Broken pipe")

    def group(commands: common.Commands) -> None:
        commands.add("show", "to a closed pipe").set_defaults(func=closed)

    assert cli.main(["show"], [group]) == 141
    assert capsys.readouterr().err == ""


def test_the_metrics_table_shows_the_gains_a_run_proposes(capsys: pytest.CaptureFixture[str]) -> None:
    summary = {
        "run_id": "r1",
        "controller": "p-only",
        "plan": {"kind": "critical-gain"},
        "metrics": {"K_crit": 19.2, "T_crit_s": 0.18, "zn_gains": {"Kp": 11.5, "Ki": 125.0, "Kd": 0.26},
                    "segments": [{"iae": 1.0}]},
        "wall_s": 1.0,
        "realtime_factor": 100.0,
    }  # fmt: skip
    print_metrics(summary, common.console())
    out = capsys.readouterr().out
    for text in ("K_crit", "zn_gains Kp", "11.5", "zn_gains Ki", "125", "zn_gains Kd", "0.26"):
        assert text in out


def test_run_ids_are_never_cut(capsys: pytest.CaptureFixture[str]) -> None:
    ids = [f"20261215T12{i:04d}Z-0123abcd-{i:05d}" for i in range(3)]
    rows = [{"run_id": r, "plan_kind": "open-loop-step", "controller": "pi-mbpi-paper", "status": "completed",
             "metrics": {"rise_time_s": 0.1234, "overshoot_pct": 12.5, "max_abs_error_rad": 0.01,
                         "phase_lag_deg": 3.0}} for r in ids]  # fmt: skip
    console = common.console()
    console.width = 80
    print_runs(rows, console)
    out = capsys.readouterr().out
    lines = [ln for ln in out.splitlines() if ln.strip()]
    for run_id, line in zip(ids, lines[1:], strict=True):
        assert line.split()[0] == run_id
        assert "open-loop-step" in line and "pi-mbpi-paper" in line and "…" not in line
