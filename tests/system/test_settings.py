"""Settings as `softarm serve`, `run` and `api` meet them: real processes, the environment and `.env`."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import uuid
from pathlib import Path

import pytest

from app.rt import shm
from tests.system.procs import SOFTARM, free_port, wait_for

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


def test_each_bad_setting_stops_serve_run_and_api_in_one_line(tmp_path: Path) -> None:
    """Before anything starts: exit 2, one line naming the variable, no panel URL, no data, no segment."""
    cases = [(var, value, cmd) for var, value in BAD_SETTINGS for cmd in COMMANDS]
    segment = f"h2-settings-{uuid.uuid4().hex[:6]}"
    for start in range(0, len(cases), 6):  # a few at a time: they all fail before starting
        procs = []
        for var, value, cmd in cases[start : start + 6]:
            env = _env(SOFTARM_DATA_DIR=str(tmp_path / "data"), SOFTARM_PORT="19202", SOFTARM_SEGMENT=segment)
            env[var] = value
            argv = [SOFTARM, *cmd]
            proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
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


def test_dotenv_sets_the_data_dir_of_a_headless_experiment(tmp_path: Path) -> None:
    (tmp_path / ".env").write_text("SOFTARM_DATA_DIR=from-dotenv\n")
    env = _env()
    r = subprocess.run([SOFTARM, "experiment", "step", "--duration", "0.5", "--json"], capture_output=True,
                       text=True, env=env, cwd=tmp_path, timeout=120)  # fmt: skip
    assert r.returncode == 0, r.stderr
    path = Path(json.loads(r.stdout)["path"])
    assert path.is_relative_to(tmp_path / "from-dotenv" / "runs") and path.is_file()
    listed = subprocess.run([SOFTARM, "runs", "list", "--json"], capture_output=True, text=True, env=env,
                            cwd=tmp_path, check=True, timeout=120)  # fmt: skip
    assert [row["path"] for row in json.loads(listed.stdout)] == [str(path)]


@pytest.mark.slow
def test_serve_takes_its_segment_and_data_dir_from_dotenv(tmp_path: Path) -> None:
    """SOFTARM_SEGMENT in .env is the default of --name; SOFTARM_DATA_DIR in .env is where the stack writes."""
    segment = f"h2-dotenv-{uuid.uuid4().hex[:6]}"
    (tmp_path / ".env").write_text(f"SOFTARM_SEGMENT={segment}\nSOFTARM_DATA_DIR=dd\nSOFTARM_PORT={free_port()}\n")
    sup = subprocess.Popen([SOFTARM, "serve", "--headless", "--no-rt", "--speed", "max"], stdout=subprocess.PIPE,
                           stderr=subprocess.DEVNULL, text=True, env=_env(), cwd=tmp_path)  # fmt: skip
    events = tmp_path / "dd" / "supervisor.jsonl"
    try:
        wait_for(lambda: shm.segment_path(segment).exists(), timeout_s=120.0)
        wait_for(lambda: events.exists() and '"recorder"' in events.read_text(), timeout_s=60.0)
    finally:
        sup.send_signal(signal.SIGTERM)
        out, _ = sup.communicate(timeout=60)
    assert sup.returncode == 0
    assert f"data in {(tmp_path / 'dd').resolve()}" in out
    assert not (tmp_path / "data").exists()
    assert not shm.segment_path(segment).exists()
