"""Settings as `softarm serve`, `run` and `api` meet them: the environment and `.env`, in-process and as real
processes (one per command)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import uuid
from pathlib import Path

import pytest

from app.rt import shm
from backend.cli import main
from tests.system.procs import SOFTARM, free_port, trap_the_work, wait_for

pytestmark = pytest.mark.system

BAD_SETTINGS = [
    ("SOFTARM_TOKEN", "abc"),
    ("SOFTARM_PORT", "abc"),
    ("SOFTARM_PORT", "70000"),
    ("SOFTARM_LEASE_S", "abc"),
    ("SOFTARM_TELEMETRY_HZ", "0"),
    ("SOFTARM_CORS_ORIGINS", "notjson"),
    ("SOFTARM_SEGMENT", "../x"),
]
COMMANDS = (["serve", "--headless", "--no-rt"], ["run", "--no-rt"], ["api"])


def _env(**values: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SOFTARM_")}
    return env | values


@pytest.fixture
def clean_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """No SOFTARM_* in the environment, a fresh working directory (no .env), the commands' work trapped."""
    for key in list(os.environ):
        if key.startswith("SOFTARM_"):
            monkeypatch.delenv(key)
    monkeypatch.chdir(tmp_path)
    trap_the_work(monkeypatch)
    return tmp_path


@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: c[0])
@pytest.mark.parametrize(("var", "value"), BAD_SETTINGS)
def test_each_bad_setting_stops_serve_run_and_api_in_one_line(
    var: str, value: str, cmd: list[str], clean_dir: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    """Before anything starts: exit 2, one line naming the variable, no panel URL, no data, no segment.

    In-process through backend.cli.main (the real commands, their work trapped); the installed
    command is run once per command below."""
    segment = f"h2-settings-{uuid.uuid4().hex[:6]}"
    for key, val in {"SOFTARM_DATA_DIR": str(clean_dir / "data"), "SOFTARM_PORT": "19202",
                     "SOFTARM_SEGMENT": segment, var: value}.items():  # fmt: skip
        monkeypatch.setenv(key, val)
    code = main(cmd)
    out, err = capsys.readouterr()
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith(f"softarm: error: {var}: "), err
    assert out == ""
    assert not any(clean_dir.iterdir())
    assert not shm.segment_path(segment).exists()


def test_a_bad_setting_stops_each_installed_command_in_one_line(tmp_path: Path) -> None:
    """The installed `softarm serve`, `run` and `api`, one real process each (at the same time)."""
    segment = f"h2-settings-{uuid.uuid4().hex[:6]}"
    procs = []
    for (var, value), cmd in zip(BAD_SETTINGS[::3], COMMANDS, strict=True):
        env = _env(SOFTARM_DATA_DIR=str(tmp_path / "data"), SOFTARM_PORT="19202", SOFTARM_SEGMENT=segment)
        env[var] = value
        proc = subprocess.Popen([SOFTARM, *cmd], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                                cwd=tmp_path)  # fmt: skip
        procs.append((var, value, cmd, proc))
    for var, value, cmd, proc in procs:
        out, err = proc.communicate(timeout=120)
        case = f"{var}={value} softarm {' '.join(cmd)}"
        assert proc.returncode == 2, (case, err)
        assert err.count("\n") == 1 and err.startswith(f"softarm: error: {var}: "), (case, err)
        assert out == "", case
    assert not any(tmp_path.iterdir())
    assert not shm.segment_path(segment).exists()


def test_dotenv_sets_the_data_dir_of_a_headless_experiment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    for key in list(os.environ):
        if key.startswith("SOFTARM_"):
            monkeypatch.delenv(key)
    monkeypatch.chdir(tmp_path)
    (tmp_path / ".env").write_text("SOFTARM_DATA_DIR=from-dotenv\n")
    assert main(["experiment", "step", "--duration", "0.5", "--json"]) == 0
    path = Path(json.loads(capsys.readouterr().out)["path"])
    assert path.is_relative_to(tmp_path / "from-dotenv" / "runs") and path.is_file()
    assert main(["runs", "list", "--json"]) == 0
    assert [row["path"] for row in json.loads(capsys.readouterr().out)] == [str(path)]


@pytest.mark.slow
def test_serve_takes_its_segment_and_data_dir_from_dotenv(tmp_path: Path) -> None:
    """SOFTARM_SEGMENT in .env is the default of --name; SOFTARM_DATA_DIR in .env is where the stack writes."""
    segment = f"h2-dotenv-{uuid.uuid4().hex[:6]}"
    (tmp_path / ".env").write_text(f"SOFTARM_SEGMENT={segment}\nSOFTARM_DATA_DIR=dd\nSOFTARM_PORT={free_port()}\n")
    sup = subprocess.Popen([SOFTARM, "serve", "--headless", "--no-rt", "--speed", "max"], stdout=subprocess.PIPE,
                           stderr=subprocess.DEVNULL, text=True, env=_env(), cwd=tmp_path)  # fmt: skip
    events = tmp_path / "dd" / "supervisor.jsonl"
    said: list[str] = []  # stdout, line by line: the URLs are printed once the server answers
    assert sup.stdout is not None
    reader = threading.Thread(target=lambda: said.extend(iter(sup.stdout.readline, "")), daemon=True)  # type: ignore[union-attr]
    reader.start()
    try:
        wait_for(lambda: shm.segment_path(segment).exists(), timeout_s=120.0)
        wait_for(lambda: events.exists() and '"recorder"' in events.read_text(), timeout_s=60.0)
        wait_for(lambda: any("data in" in line for line in said), timeout_s=60.0)
    finally:
        sup.send_signal(signal.SIGTERM)
        sup.wait(timeout=60)
        reader.join(10)
        sup.stdout.close()
    assert sup.returncode == 0
    assert f"data in {(tmp_path / 'dd').resolve()}" in "".join(said)
    assert not (tmp_path / "data").exists()
    assert not shm.segment_path(segment).exists()
