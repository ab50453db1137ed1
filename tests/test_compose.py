"""docker-compose.yml, the Dockerfile and .dockerignore, checked without Docker.

Docker is not needed (nor run): the compose file is read as YAML, each service's command is
parsed by the real `softarm` parser and run with --help, and the Dockerfile's COPY sources
are looked up in the checkout.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import re
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest
import yaml

from app.settings import Settings
from backend.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "docker-compose.yml"
DOCKERFILE = ROOT / "Dockerfile"
DOCKERIGNORE = ROOT / ".dockerignore"
SOFTARM = str(Path(sys.executable).parent / "softarm")

SERVICES = {"control", "recorder", "api", "viewer"}
READERS = SERVICES - {"control"}
SUBCOMMANDS = {"control": "control", "recorder": "record", "api": "api", "viewer": "viewer"}
# ${VAR}, ${VAR:-default}, ${VAR:?error} and the like; $$ is a literal $.
INTERPOLATION = re.compile(r"\$\{(?P<name>\w+)(?P<rest>[^}]*)\}")
VARIABLES = {"SOFTARM_TOKEN": "compose-test-token-0123"}


def _interpolate(value: Any) -> Any:
    """What Compose hands Docker, with VARIABLES as the environment."""
    if isinstance(value, str):
        return INTERPOLATION.sub(lambda m: VARIABLES[m["name"]], value).replace("$$", "$")
    if isinstance(value, list):
        return [_interpolate(v) for v in value]
    if isinstance(value, dict):
        return {k: _interpolate(v) for k, v in value.items()}
    return value


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    assert COMPOSE.is_file(), "docker-compose.yml: missing at the top of the repository"
    doc = yaml.safe_load(COMPOSE.read_text())
    assert isinstance(doc, dict), "docker-compose.yml: not a YAML mapping"
    return dict(_interpolate(doc))


@pytest.fixture(scope="module")
def services(compose: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return dict(compose["services"])


def argv_of(service: dict[str, Any]) -> list[str]:
    command = service["command"]
    return shlex.split(command) if isinstance(command, str) else [str(a) for a in command]


def env_of(service: dict[str, Any]) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):  # the KEY=VALUE list form
        env = dict(item.partition("=")[::2] for item in env)
    return {str(k): str(v) for k, v in env.items()}


def parse(argv: list[str], capsys: pytest.CaptureFixture[str]) -> argparse.Namespace:
    """The real `softarm` parser on argv (without the leading "softarm"); a bad option fails."""
    try:
        return build_parser().parse_args(argv)
    except SystemExit as exc:
        pytest.fail(f"softarm {shlex.join(argv)}: rejected (exit {exc.code}): {capsys.readouterr().err.strip()}")


def option(argv: list[str], name: str) -> str:
    assert name in argv, f"{shlex.join(argv)}: {name} expected"
    return argv[argv.index(name) + 1]


# -- the compose file --------------------------------------------------------------------------


def test_compose_declares_the_services_and_the_data_volume(compose: dict[str, Any]) -> None:
    assert set(compose["services"]) == SERVICES
    assert "data" in compose.get("volumes", {})


def test_only_the_token_is_taken_from_the_environment_and_it_is_required() -> None:
    found = {m["name"]: m["rest"] for m in INTERPOLATION.finditer(COMPOSE.read_text())}
    assert set(found) == set(VARIABLES)
    assert found["SOFTARM_TOKEN"].startswith(":?"), "SOFTARM_TOKEN: required (${SOFTARM_TOKEN:?...})"


def test_every_service_uses_the_one_dockerfile(services: dict[str, dict[str, Any]]) -> None:
    builds = {json.dumps(s.get("build"), sort_keys=True) for s in services.values()}
    assert len(builds) == 1, f"one build for all services, got {builds}"
    build = next(iter(services.values()))["build"]
    context = ROOT / (build if isinstance(build, str) else build.get("context", "."))
    dockerfile = "Dockerfile" if isinstance(build, str) else build.get("dockerfile", "Dockerfile")
    assert context.resolve() == ROOT
    assert (context / dockerfile).resolve() == DOCKERFILE
    assert DOCKERFILE.is_file()
    assert len({s.get("image") for s in services.values()}) == 1


def test_control_may_run_in_real_time(services: dict[str, dict[str, Any]]) -> None:
    control = services["control"]
    assert "SYS_NICE" in control.get("cap_add", [])
    ulimits = control["ulimits"]

    def hard(limit: Any) -> int:
        return int(limit["hard"] if isinstance(limit, dict) else limit)

    assert hard(ulimits["rtprio"]) >= 50, "the loop asks for SCHED_FIFO priority 50 (app/rt/loop.py)"
    assert hard(ulimits["memlock"]) == -1, "mlockall needs an unlimited memlock limit"


def test_the_readers_share_controls_ipc_pid_and_network(services: dict[str, dict[str, Any]]) -> None:
    assert services["control"]["ipc"] == "shareable"
    for name in READERS:
        s = services[name]
        # /dev/shm/<segment> and the writer pid in its header mean the same in every service.
        assert s["ipc"] == "service:control", name
        assert s["pid"] == "service:control", name
        depends = s["depends_on"]
        assert depends["control"]["condition"] == "service_healthy", name
    assert "healthcheck" in services["control"]
    # The API proxies the viewer at 127.0.0.1 (backend/main.py): one network namespace.
    assert services["api"]["network_mode"] == services["viewer"]["network_mode"] == "service:control"
    port = env_of(services["api"])["SOFTARM_PORT"]
    published = [str(p).rsplit(":", 1)[-1] for p in services["control"].get("ports", [])]
    assert port in published, "the API's port is published on control, whose network api shares"


def test_every_command_is_a_real_softarm_command(
    services: dict[str, dict[str, Any]], capsys: pytest.CaptureFixture[str]
) -> None:
    for name, service in services.items():
        argv = argv_of(service)
        assert argv[0] == "softarm", f"{name}: the command must be `softarm ...`, got {argv}"
        args = parse(argv[1:], capsys)
        subcommand = next(a for a in argv[1:] if not a.startswith("-"))
        assert subcommand == SUBCOMMANDS[name], name
        assert callable(args.func), name
    # And the installed command knows them (one process each, side by side).
    procs = {
        name: subprocess.Popen([SOFTARM, sub, "--help"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for name, sub in SUBCOMMANDS.items()
    }
    for name, proc in procs.items():
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, f"softarm {SUBCOMMANDS[name]} --help: {err}"
        assert f"usage: softarm {SUBCOMMANDS[name]}" in out


def test_commands_and_settings_agree(services: dict[str, dict[str, Any]], monkeypatch: pytest.MonkeyPatch) -> None:
    envs = {name: env_of(s) for name, s in services.items()}
    fields = set(Settings.model_fields)
    for name, env in envs.items():
        unknown = {k for k in env if k.startswith("SOFTARM_") and k.removeprefix("SOFTARM_").lower() not in fields}
        assert not unknown, f"{name}: not settings of app/settings.py: {unknown}"
        for key, value in env.items():
            monkeypatch.setenv(key, value)
        Settings(_env_file=None)  # type: ignore[call-arg]  # valid values
    env = envs["api"]
    assert env["SOFTARM_HOST"] == "0.0.0.0", "the API must listen beyond the container's localhost"
    assert len({e["SOFTARM_SEGMENT"] for e in envs.values()}) == 1
    segment = env["SOFTARM_SEGMENT"]
    control, recorder, viewer = (argv_of(services[n]) for n in ("control", "recorder", "viewer"))
    assert option(control, "--name") == option(recorder, "--name") == option(viewer, "--segment") == segment
    # The recorder writes where the API reads, on the shared volume.
    data_dir = option(recorder, "--data-dir")
    assert data_dir == env["SOFTARM_DATA_DIR"] == envs["recorder"]["SOFTARM_DATA_DIR"]
    for name in ("recorder", "api"):
        assert f"data:{data_dir}" in services[name]["volumes"], name
    # The viewer is where the API's proxy looks (127.0.0.1:SOFTARM_VISER_PORT) and finds the API.
    assert option(viewer, "--host") == "127.0.0.1"
    assert option(viewer, "--port") == env["SOFTARM_VISER_PORT"]
    api_url = urlsplit(option(viewer, "--api-url"))
    assert (api_url.hostname, str(api_url.port)) == ("127.0.0.1", env["SOFTARM_PORT"])
    assert "--token" not in viewer, "the token comes from SOFTARM_TOKEN (not on a command line)"


def test_healthchecks_are_valid_python_on_the_services_settings(services: dict[str, dict[str, Any]]) -> None:
    assert {name for name, s in services.items() if "healthcheck" in s} >= {"control", "api"}
    for name, service in services.items():
        if "healthcheck" not in service:
            continue
        test = service["healthcheck"]["test"]
        assert test[:3] == ["CMD", "python", "-c"], f"{name}: exec form, python -c"
        code = test[3]
        compile(code, f"<{name} healthcheck>", "exec")
        for var in re.findall(r"os\.environ\['(\w+)'\]", code):
            assert var in env_of(service), f"{name}: the healthcheck reads ${var}, which the service lacks"
    api = services["api"]["healthcheck"]["test"][3]
    assert "/api/health" in api and "SOFTARM_TOKEN" in api


def test_softarm_viewer_takes_the_options_of_python_m_backend_viewer(services: dict[str, dict[str, Any]]) -> None:
    from backend.viewer import build_parser as viewer_parser

    # The compose file's viewer command means the same to both parsers (one definition).
    argv = argv_of(services["viewer"])[1:]
    ours = vars(build_parser().parse_args(argv))
    direct = vars(viewer_parser().parse_args(argv[1:]))
    assert {k: ours[k] for k in direct if k != "verbose"} == {k: v for k, v in direct.items() if k != "verbose"}


# -- the Dockerfile and .dockerignore ----------------------------------------------------------


def instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of the Dockerfile, continuation lines joined."""
    out: list[tuple[str, str]] = []
    pending = ""
    for line in DOCKERFILE.read_text().splitlines():
        stripped = line.strip()
        if not pending and (not stripped or stripped.startswith("#")):
            continue
        if stripped.endswith("\\"):
            pending += stripped[:-1] + " "
            continue
        full = (pending + stripped).strip()
        pending = ""
        word, _, rest = full.partition(" ")
        out.append((word.upper(), rest.strip()))
    return out


def ignore_patterns() -> list[str]:
    lines = (ln.strip() for ln in DOCKERIGNORE.read_text().splitlines())
    return [ln.rstrip("/") for ln in lines if ln and not ln.startswith("#")]


def ignored(path: str, patterns: list[str]) -> bool:
    path = path.strip("/")
    for pat in patterns:
        for p in (pat, pat.removeprefix("**/")):
            if fnmatch.fnmatch(path, p) or path.startswith(p + "/"):
                return True
    return False


def test_dockerfile_stages_and_copies() -> None:
    stages: list[str] = []
    bases: list[str] = []
    copied_from: list[tuple[str, list[str]]] = []
    patterns = ignore_patterns()
    for word, rest in instructions():
        if word == "FROM":
            parts = rest.split()
            bases.append(parts[0])
            stages.append(parts[2] if len(parts) == 3 and parts[1].upper() == "AS" else "")
        elif word in ("COPY", "ADD"):
            args = json.loads(rest) if rest.startswith("[") else shlex.split(rest)
            flags = dict(a.removeprefix("--").partition("=")[::2] for a in args if a.startswith("--"))
            paths = [a for a in args if not a.startswith("--")]
            sources = paths[:-1]
            assert sources, f"{word} {rest}: no source"
            if "from" in flags:
                assert flags["from"] in stages[:-1], f"{word} {rest}: no earlier stage {flags['from']!r}"
                copied_from.append((flags["from"], paths))
                continue
            for src in sources:
                assert (ROOT / src).exists(), f"{word} {src}: not in the repository"
                assert not ignored(src, patterns), f"{word} {src}: excluded by .dockerignore"
    assert bases[0].startswith("node:20-slim") and stages[0], "the frontend builds in a node:20-slim stage"
    assert bases[-1].startswith("python:3.11-slim"), "the final image is python:3.11-slim"
    assert (stages[0], ["/src/frontend/dist", "/app/frontend/dist"]) in copied_from
    runs = " ".join(rest for word, rest in instructions() if word == "RUN")
    assert "npm ci" in runs and "npm run build" in runs
    assert "build" in json.loads((ROOT / "frontend" / "package.json").read_text())["scripts"]
    assert re.search(r"pip install [^&]*-e \.", runs), "the project is installed from pyproject.toml"


def test_dockerignore_keeps_the_checkouts_clutter_out() -> None:
    patterns = ignore_patterns()
    for path in (".venv", "data", "node_modules", "frontend/node_modules", ".git", ".env", "frontend/dist"):
        assert ignored(path, patterns), path
    for path in ("app/rt/__pycache__/shm.cpython-311.pyc", ".pytest_cache", ".mypy_cache", ".ruff_cache"):
        assert ignored(path, patterns), path
