"""Starting, waiting for and stopping the real processes the system tests run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import httpx

from app.rt import shm
from drivers.process import terminate
from drivers.testbed.process import EmulatorProcess

SOFTARM = str(Path(sys.executable).parent / "softarm")
LOG_DIR = Path(os.environ.get("SOFTARM_TEST_LOGS", "/tmp"))
T = TypeVar("T")


def free_port() -> int:
    """A TCP port nobody listens on (now)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(predicate: Callable[[], T], timeout_s: float = 30.0, poll_s: float = 0.05) -> T:
    """The predicate's first truthy value, polling until the timeout (then AssertionError)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s} s")


def start_control(name: str, *extra: str, rt: bool = False) -> subprocess.Popen[bytes]:
    """`softarm control` on segment `name`, returned once it publishes samples.

    rt: at its real-time settings, as `softarm control` starts by default (SCHED_FIFO, its own CPU:
    the testbed's tests, in the serial pass); otherwise --no-rt, beside the suite's other processes."""
    log = LOG_DIR / f"{name}.log"
    with log.open("wb") as err:
        proc = subprocess.Popen([SOFTARM, "control", "--name", name, *([] if rt else ["--no-rt"]), *extra],
                                stderr=err)  # fmt: skip

    def publishing() -> bool:
        if proc.poll() is not None:
            raise RuntimeError(f"control process died: {log.read_text()}")
        try:
            reader = shm.SegmentReader(name)
        except shm.SegmentError:
            return False
        ok = reader.writer_pid == proc.pid and reader.head > 100
        reader.close()
        return ok

    try:
        wait_for(publishing, timeout_s=60.0)
    except AssertionError:
        proc.kill()
        raise
    return proc


def start_recorder(name: str, data_dir: Path) -> subprocess.Popen[bytes]:
    """`softarm record` for segment `name` into data_dir."""
    log = LOG_DIR / f"{name}-recorder.log"
    with log.open("ab") as err:
        return subprocess.Popen([SOFTARM, "-v", "record", "--name", name, "--data-dir", str(data_dir)], stderr=err)


def wait_attached(proc: subprocess.Popen[bytes], name: str, timeout_s: float = 60.0) -> None:
    """Until `proc` has segment `name` mapped (a recorder that has started reading it: a run before
    that, at a fast simulator, could leave the ring before the recorder sees it)."""
    path = str(shm.segment_path(name))

    def mapped() -> bool:
        if proc.poll() is not None:
            raise RuntimeError(f"process {proc.pid} exited with {proc.returncode}")
        try:
            return path in Path(f"/proc/{proc.pid}/maps").read_text()
        except OSError:
            return False

    wait_for(mapped, timeout_s=timeout_s)


SPARE_RECORDER = """
import sys
from pathlib import Path
from app.rt import recorder
print("imported", flush=True)
sys.stdin.readline()
sys.exit(recorder.main(sys.argv[1], Path(sys.argv[2])))
"""


def spare_recorder(name: str, data_dir: Path) -> subprocess.Popen[bytes]:
    """A recorder process with its imports done, that starts when go() is called on it (a restart
    that takes milliseconds, whatever the machine's load)."""
    log = (LOG_DIR / f"{name}-recorder.log").open("ab")
    proc = subprocess.Popen([sys.executable, "-c", SPARE_RECORDER, name, str(data_dir)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log)  # fmt: skip
    log.close()
    assert proc.stdout is not None and proc.stdout.readline().strip() == b"imported"
    proc.stdout.close()
    return proc


def go(proc: subprocess.Popen[bytes]) -> None:
    """Start a spare recorder."""
    assert proc.stdin is not None
    proc.stdin.write(b"go\n")
    proc.stdin.close()


def stop(proc: subprocess.Popen[bytes] | EmulatorProcess, timeout_s: float = 20.0) -> None:
    """SIGTERM and wait (kill if it does not stop)."""
    if isinstance(proc, EmulatorProcess):
        proc.stop(timeout_s)
    else:
        terminate(proc, timeout_s)


def alive(pid: int) -> bool:
    """True while a process with this pid exists (and is not a zombie of ours)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def events(data_dir: Path) -> list[dict[str, Any]]:
    """The supervisor's events (data/supervisor.jsonl), oldest first."""
    path = data_dir / "supervisor.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def child_pid(data_dir: Path, child: str) -> int:
    """The pid of the supervisor's current `child` (its last start)."""
    started = [e for e in events(data_dir) if e["child"] == child and e["event"] in ("started", "restarted")]
    return int(started[-1]["pid"])


def start_serve(name: str, data_dir: Path, port: int, *extra: str, rt: bool = False) -> subprocess.Popen[bytes]:
    """`softarm serve --headless` on segment `name`, returned once its API server has been started.

    rt: the control process takes SCHED_FIFO and its own CPU (a test of the testbed link in real
    time; otherwise --no-rt, so that the suite's other processes are not crowded off a core)."""
    env = {**os.environ, "SOFTARM_PORT": str(port)}
    before = len(events(data_dir))
    log = (LOG_DIR / f"{name}-serve.log").open("wb")
    proc = subprocess.Popen(
        [SOFTARM, "serve", "--headless", "--name", name, *([] if rt else ["--no-rt"]), "--data-dir", str(data_dir),
         *extra],
        stdout=subprocess.DEVNULL, stderr=log, env=env,
    )  # fmt: skip
    log.close()
    try:
        wait_for(lambda: proc.poll() is None and any(e["child"] == "api" for e in events(data_dir)[before:]), 90.0)
    except AssertionError:
        proc.kill()
        raise
    return proc


def start_stack(
    command: str,
    data_dir: Path,
    token: str,
    *extra: str,
    ports: dict[str, int] | None = None,
    ready: Callable[[str], bool] | None = None,
    log: Path | None = None,
) -> tuple[subprocess.Popen[bytes], str, str]:
    """`softarm run|serve` (`command`, with `extra`) on a segment and an API port of its own (and the
    SOFTARM_* `ports` given), returned as (process, its URL, its segment) once /api/health says ok
    with `token` and `ready(url)` holds; its output to `log` (else nowhere)."""
    name = f"softarm-stack-{uuid.uuid4().hex[:8]}"
    port = free_port()
    env = {**os.environ, "SOFTARM_PORT": str(port), "SOFTARM_TOKEN": token,
           **{k: str(v) for k, v in (ports or {}).items()}}  # fmt: skip
    out = log.open("wb") if log is not None else subprocess.DEVNULL
    try:
        proc = subprocess.Popen([SOFTARM, command, "--no-rt", "--name", name, "--data-dir", str(data_dir), *extra],
                                stdout=out, stderr=subprocess.STDOUT, env=env)  # fmt: skip
    finally:
        if log is not None:
            out.close()  # type: ignore[union-attr]
    url = f"http://127.0.0.1:{port}"

    def up() -> bool:
        try:
            health = httpx.get(f"{url}/api/health", headers={"Authorization": f"Bearer {token}"}).json()
        except httpx.HTTPError:
            return False
        return health.get("status") == "ok" and (ready is None or ready(url))

    try:
        wait_for(up, timeout_s=90.0)
    except AssertionError:
        proc.kill()
        raise
    return proc, url, name


def softarm(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """Run one `softarm` command to its end (stdout and stderr captured as text)."""
    return softarms((list(args), env or {}))[0]


def softarms(*commands: tuple[list[str], dict[str, str]]) -> list[subprocess.CompletedProcess[str]]:
    """Run several `softarm` commands (arguments, extra environment) side by side, each to its end."""
    procs = [subprocess.Popen([SOFTARM, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env={**os.environ, **env}) for args, env in commands]  # fmt: skip
    done = []
    for proc in procs:
        try:
            out, err = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        done.append(subprocess.CompletedProcess(proc.args, proc.returncode, out, err))
    return done


def start_emulator(tmp_path: Path, *faults: str, log_path: Path | None = None) -> tuple[EmulatorProcess, str]:
    """`softarm emulate-testbed` on a free port, as a lab starts it (its real-time settings: a device
    keeps its 2 kHz): the process and its HOST:PORT; `stop()` on it gives its counters."""
    with (log_path or LOG_DIR / f"emulator-{uuid.uuid4().hex[:6]}.log").open("wb") as log:
        emulator = EmulatorProcess(*faults, log=log, command=(SOFTARM, "emulate-testbed"))
    return emulator, emulator.addr


# The work a valid `softarm` command would start (a server, a loop, a benchmark, a run): a test
# that runs a command in-process with bad input replaces these with a trap, so that an input that
# slips through fails the test instead of starting anything.
WORK = (
    "app.rt.procman.Supervisor.run",
    "app.rt.control_main.run",
    "app.rt.recorder.main",
    "app.report.build.build_report",
    "app.bench.bench_sim",
    "app.rt.bench.bench_loop",
    "app.studies.bench.bench_sweep",
    "app.studies.sweep.run_sweep",
    "app.studies.robustness.robustness_map",
    "app.studies.tune.tune",
    "app.studies.adaptive.bench_adaptive",
    "app.experiments.service.run_experiment",
    "backend.bench.bench_api",
    "backend.main.serve",
    "backend.viewer._main.run_args",
)


def _trap(*args: Any, **kwargs: Any) -> Any:
    raise AssertionError("a bad input reached the work it would start")


def trap_the_work(monkeypatch: Any) -> None:
    """Replace every WORK function with one that fails the test (a pytest MonkeyPatch undoes it)."""
    for target in WORK:
        monkeypatch.setattr(target, _trap)


class ServedApp:
    """An ASGI app under uvicorn in a thread of the test, on a free port (real sockets, in-process).

    `lifespan` as uvicorn takes it: "on" runs the app's start-up (the API server's watchers).
    """

    def __init__(self, app: Any, lifespan: str = "on", port: int | None = None) -> None:
        import threading

        import uvicorn

        self.port = port if port is not None else free_port()
        config = uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning", lifespan=lifespan)
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, name="uvicorn", daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def __enter__(self) -> ServedApp:
        self.thread.start()
        wait_for(lambda: self.server.started, timeout_s=10.0)
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(10.0)
