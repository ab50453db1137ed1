"""`softarm report`: the report, its figures, its tables and the runs it catalogues."""

from __future__ import annotations

import logging
import re
from pathlib import Path

import pytest

from app.experiments.catalog import Catalog
from app.report.build import _Steps, build_report, report_steps, run_specs

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
RUN_ID = re.compile(r"`(\d{8}T\d{6}Z-[0-9a-f]{8})`")


def _section(text: str, title: str) -> str:
    """The body of the level-2 section `title` (up to the next level-2 heading)."""
    start = text.index(f"## {title}\n")
    end = text.find("\n## ", start + 1)
    return text[start : end if end >= 0 else len(text)]


STEPS: list[tuple[str, int, int]] = []
"""The progress callback's calls during the module's build."""


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, str]:
    """Build the report once for the module: (report path, data dir, report text)."""
    out = tmp_path_factory.mktemp("report")
    data = tmp_path_factory.mktemp("data")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SOFTARM_DATA_DIR", str(data))
        path = build_report(out, seed=0, progress=lambda what, done, total: STEPS.append((what, done, total)))
    return path, data, path.read_text(encoding="utf-8")


@pytest.mark.slow
def test_progress_is_reported_step_by_step(built: tuple[Path, Path, str]) -> None:
    total = report_steps()
    assert [(done, n) for _, done, n in STEPS] == [(k, total) for k in range(1, total + 1)]
    whats = [what for what, _, _ in STEPS]
    assert whats[0] == f"run {run_specs()[0].experiment} · {run_specs()[0].controller}"
    assert "critical gain without friction" in whats
    assert "figure fig09" in whats
    assert whats[-1] == f"wrote {built[0]}"


@pytest.mark.slow
def test_report_written_with_valid_figures(built: tuple[Path, Path, str]) -> None:
    path, _, text = built
    assert path.name == "report.md" and path.is_file()
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", text)
    assert len(figures) >= 10
    for name in figures:
        png = path.parent / name
        assert png.is_file(), name
        data = png.read_bytes()
        assert data.startswith(PNG_SIGNATURE), name
        assert len(data) > 10_000, name
    for fig in ("fig09", "fig12", "fig13", "fig14", "fig17", "fig18", "fig19", "fig20"):
        assert any(n.startswith(fig) for n in figures), fig


@pytest.mark.slow
def test_notes_table_lists_key_quantities(built: tuple[Path, Path, str]) -> None:
    notes = _section(built[2], "The paper's numbers")
    assert "| quantity | paper | NOTES recomputed | softarm (now) | note |" in notes
    rows = {line.split("|")[1].strip() for line in notes.splitlines() if line.startswith("| ")}
    for key in ("T_J", "ζ", "K_J", "T_L", "T_A", "H2", "H3", "K_crit"):
        assert any(r == key or r.startswith(f"{key} ") for r in rows), key
    # Recomputed, not typed in: the printed parameters give T_J 0.03169 and K_J 0.391.
    assert "| T_J (s) | 0.032 | 0.03169 | 0.03169 |" in notes
    assert "| K_J (rad per kg/cm²) | 0.3 | 0.391 | 0.391 |" in notes


@pytest.mark.slow
def test_outcome_and_defaults_sections(built: tuple[Path, Path, str]) -> None:
    text = built[2]
    outcome = _section(text, "Outcome")
    assert "max tracking error ≤ 1/3" in outcome
    assert "Demand 3" in outcome
    assert "Where the simulator disagrees with the paper" in outcome
    defaults = _section(text, "Why the defaults differ from the paper's gains")
    assert "pi-mbpi-paper" in defaults and "ζ_min retuned" in defaults


@pytest.mark.slow
def test_catalog_holds_the_listed_runs(built: tuple[Path, Path, str]) -> None:
    _, data, text = built
    listed = RUN_ID.findall(_section(text, "Runs"))
    assert len(listed) == len(set(listed)) == len(run_specs())
    with Catalog(data) as catalog:
        for run_id in listed:
            entry = catalog.get(run_id)
            assert entry is not None, run_id
            assert entry.path.is_file(), run_id
            assert entry.status == "completed"
        assert len(catalog) == len(listed)


def test_each_step_is_logged_at_info_and_passed_on(caplog: pytest.LogCaptureFixture) -> None:
    seen: list[tuple[str, int, int]] = []
    step = _Steps(2, lambda what, done, total: seen.append((what, done, total)))
    with caplog.at_level(logging.INFO, logger="app.report.build"):
        step("run step · pid-zn")
        step("figure fig09")
    assert seen == [("run step · pid-zn", 1, 2), ("figure fig09", 2, 2)]
    assert [r.getMessage() for r in caplog.records] == ["report 1/2: run step · pid-zn", "report 2/2: figure fig09"]
    _Steps(1, None)("no callback: only the log")


def test_the_cli_drives_its_progress_bar_from_the_builds_steps(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """`softarm report` hands build_report a callback that advances its bar to the last step."""
    import app.report.build as build
    from app.cli import main

    seen: list[tuple[float, float | None]] = []

    def fake_build(out_dir: Path, seed: int = 0, progress=None) -> Path:  # type: ignore[no-untyped-def]
        total = build.report_steps()
        for k in range(1, total + 1):
            progress(f"step {k}", k, total)
        return Path(out_dir) / "report.md"

    import rich.progress

    update = rich.progress.Progress.update

    def spy(self, task, **kw):  # type: ignore[no-untyped-def]
        update(self, task, **kw)
        seen.append((self.tasks[0].completed, self.tasks[0].total))

    monkeypatch.setattr(build, "build_report", fake_build)
    monkeypatch.setattr(rich.progress.Progress, "update", spy)
    monkeypatch.setenv("SOFTARM_DATA_DIR", str(tmp_path / "data"))
    assert main(["report", "--out", str(tmp_path / "r")]) == 0
    assert seen[-1] == (build.report_steps(), build.report_steps())
    assert "report written to" in capsys.readouterr().out
