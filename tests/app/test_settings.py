"""One settings object for every process: environment and `.env`, one-line errors, `.env.example` true."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from app.errors import UsageError
from app.experiments.catalog import data_dir
from app.settings import Settings, env_name, load_settings

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def clean_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """No SOFTARM_* in the environment, and a fresh working directory (no .env)."""
    for key in list(os.environ):
        if key.startswith("SOFTARM_"):
            monkeypatch.delenv(key)
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize(
    ("variable", "value"),
    [
        ("SOFTARM_TOKEN", "abc"),
        ("SOFTARM_PORT", "abc"),
        ("SOFTARM_PORT", "70000"),
        ("SOFTARM_PORT", "0"),
        ("SOFTARM_VISER_PORT", "-1"),
        ("SOFTARM_LEASE_S", "abc"),
        ("SOFTARM_LEASE_S", "nan"),
        ("SOFTARM_TELEMETRY_HZ", "0"),
        ("SOFTARM_TELEMETRY_HZ", "inf"),
        ("SOFTARM_CORS_ORIGINS", "notjson"),
        ("SOFTARM_CORS_ORIGINS", '{"a": 1}'),
        ("SOFTARM_SEGMENT", "../x"),
        ("SOFTARM_SEGMENT", ".hidden"),
    ],
)
def test_a_bad_setting_is_one_line_naming_it(
    variable: str, value: str, clean_env: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(variable, value)
    with pytest.raises(UsageError) as info:
        load_settings()
    message = str(info.value)
    assert message.startswith(f"{variable}: ") and "\n" not in message
    if variable == "SOFTARM_TOKEN":
        assert value not in message.removeprefix(variable)  # a secret is not echoed
    (clean_env / ".env").write_text(f"{variable}={value}\n")  # the same from .env
    monkeypatch.delenv(variable)
    with pytest.raises(UsageError, match=f"^{variable}: "):
        load_settings()


def test_dotenv_in_the_working_directory_is_read_and_the_environment_wins(
    clean_env: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (clean_env / ".env").write_text("SOFTARM_DATA_DIR=from-dotenv\nSOFTARM_SEGMENT=h2-dotenv\n")
    assert data_dir() == (clean_env / "from-dotenv").resolve()  # the catalog's default
    assert load_settings().segment == "h2-dotenv"
    monkeypatch.setenv("SOFTARM_DATA_DIR", str(clean_env / "from-env"))
    assert data_dir() == (clean_env / "from-env").resolve()
    monkeypatch.setenv("SOFTARM_DATA_DIR", "")  # empty: unset
    assert data_dir() == (clean_env / "from-dotenv").resolve()


def test_the_cli_defaults_come_from_the_settings(clean_env: Path) -> None:
    from app.cli.common import data_root
    from app.cli.rt import segment_name

    (clean_env / ".env").write_text("SOFTARM_DATA_DIR=dd\nSOFTARM_SEGMENT=h2-dotenv\n")
    assert segment_name(None) == "h2-dotenv"
    assert segment_name("h2-given") == "h2-given"  # an explicit --name wins
    assert data_root(None) == (clean_env / "dd").resolve()
    assert data_root("elsewhere") == (clean_env / "elsewhere").resolve()


def test_the_server_uses_the_same_object() -> None:
    import backend.deps
    import backend.main

    assert backend.main.Settings is Settings and backend.deps.Settings is Settings  # no copy of its own
    s = Settings(segment="h2-x", token="t" * 12, data_dir=Path("/tmp/h2"))  # type: ignore[call-arg]
    assert s.data_root == Path("/tmp/h2")


def test_env_example_lists_every_setting_and_only_those() -> None:
    text = (ROOT / ".env.example").read_text()
    listed = set(re.findall(r"^#?\s*(SOFTARM_\w+)=", text, flags=re.MULTILINE))
    assert listed == {env_name(f) for f in Settings.model_fields}
    values = {m[1].removeprefix("SOFTARM_").lower(): m[2] for m in re.finditer(r"^(SOFTARM_\w+)=(.*)$", text, re.M)}
    Settings(_env_file=None, **values)  # type: ignore[call-arg]  # and the values it gives are valid


def test_the_3d_views_port_is_not_the_api_servers(clean_env: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SOFTARM_PORT", "19301")
    monkeypatch.setenv("SOFTARM_VISER_PORT", "19301")
    with pytest.raises(UsageError, match=r"^SOFTARM_VISER_PORT: a port other than SOFTARM_PORT.*\(got '19301'\)$"):
        load_settings()
    monkeypatch.setenv("SOFTARM_VISER_PORT", "19302")
    assert load_settings().viser_port == 19302


@pytest.mark.parametrize("host", ["nosuchhost.invalid", "10.99.99.99"])
@pytest.mark.parametrize("command", [["serve", "--headless", "--no-rt", "--name", "r3-host"], ["api"]])
def test_a_host_this_machine_cannot_listen_on_is_one_line_naming_it(
    host: str, command: list[str], clean_env: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Unresolvable, or not an address of this machine: exit 2 before anything starts, not 'internal error'."""
    from backend.cli import main

    monkeypatch.setenv("SOFTARM_HOST", host)
    monkeypatch.setenv("SOFTARM_PORT", "19303")
    assert main([*command, *(["--data-dir", str(clean_env / "data")] if command[0] == "serve" else [])]) == 2
    out, err = capsys.readouterr()
    assert (
        out == ""
        and err.count("\n") == 1
        and err.startswith(f"softarm: error: SOFTARM_HOST: cannot listen on '{host}'")
    )
    assert not (clean_env / "data").exists()
