"""Every `softarm` command and its bad input: one line, exit status 2, nothing written; every --help.

Most cases run in-process through `backend.cli.main` (the real parser and commands; fast),
with the work a valid input would start (a server, a loop, a benchmark) replaced by a trap
(tests/system/procs.py: trap_the_work), so that an input that slips through fails the test
instead of starting anything. A handful run as real subprocesses of the installed `softarm`
(tests/system/test_cli.py has more).
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from app.experiments.plans import StepPlan
from app.experiments.service import run_experiment
from backend.cli import build_commands, main
from tests.system.procs import SOFTARM, free_port, trap_the_work

pytestmark = pytest.mark.system

FILE = "{file}"  # a path that is a regular file, filled in per test
SMALL_MAP = ["robustness", "--x", "J=0.01:0.02:2", "--y", "T_C=0.1:0.2:2", "--plan-set", "duration_s=0.5"]

# (argv, what the one line must name). FILE stands for an existing regular file.
BAD_INPUT: list[tuple[list[str], str]] = [
    ([], "COMMAND"),
    (["frobnicate"], "frobnicate"),
    (["experiment"], "PLAN"),
    (["experiment", "zigzag"], "PLAN"),
    (["experiment", "step", "--seed", "99999999999999999999"], "--seed"),
    (["experiment", "step", "--seed", "-1"], "--seed"),
    (["experiment", "step", "--seed", "1.5"], "--seed"),
    (["experiment", "step", "--duration", "1e-9"], "duration_s"),
    (["experiment", "step", "--duration", "0"], "duration_s"),
    (["experiment", "step", "--duration", "4000"], "duration_s"),
    (["experiment", "step", "--duration", "nan"], "--duration"),
    (["experiment", "step", "--duration", "1e400"], "--duration"),
    (["experiment", "step", "--set", "duration_s=1e-9"], "duration_s"),
    (["experiment", "step", "--duration", "3", "--set", "duration_s=2"], "duration_s: given twice"),
    (["control", "--driver", "sim", "--testbed-addr", "127.0.0.1:47100"], "--testbed-addr: only the testbed"),
    (["serve", "--headless", "--testbed-addr", "127.0.0.1:47100"], "--testbed-addr: only the testbed"),
    (["experiment", "critical-gain", "--set", "kp_low=10", "--set", "kp_high=1"], "kp_high"),
    (["experiment", "step", "--controller", "pid", "--set", "Kp=true"], "Kp"),
    (["experiment", "step", "--controller", "pid", "--set", "Kp=null"], "Kp"),
    (["experiment", "step", "--controller", "pid", "--set", "Kp=1e400"], "Kp"),
    (["experiment", "step", "--controller", "pid", "--set", "Kp=-inf"], "Kp"),
    (["experiment", "step", "--controller", "lqr"], "--controller"),
    (["experiment", "step", "--set", "steps=[[0.5, NaN]]"], "steps"),
    (["experiment", "step", "--set", "steps=[[true, 0.3]]"], "steps"),
    (["experiment", "step", "--set", "Kp_pos"], "--set"),
    (["experiment", "open-loop-step", "--set", "step_at_s=5"], "step_at_s"),
    (["experiment", "open-loop-step", "--set", "Kp_pos=3"], "Kp_pos"),
    (["experiment", "relay", "--set", "settle_s=5.8"], "settle_s"),
    (["experiment", "step", "--plant", "J=nan"], "J"),
    (["experiment", "step", "--model", "B=inf"], "B"),
    (["experiment", "step", "--data-dir", FILE], "--data-dir"),
    (["experiment", "step", "--data-dir", FILE + "/sub"], "--data-dir"),
    (["runs", "list", "--data-dir", "/proc/nope"], "--data-dir: cannot write in /proc"),
    (["robustness", "--x", "J=-1:0.02:2", "--y", "T_C=0.1:0.2:2"], "J: Input should be greater than or equal to"),
    (["experiment", "step", "--data-dir", "/sys/kernel/x"], "--data-dir: cannot write in /sys/kernel"),
    (["serve", "--headless", "--data-dir", "/proc/nope"], "--data-dir"),
    (["analyze", "--controller", "pid", "--set", "Kp=1e300"], "Kp"),
    (["analyze", "--controller", "p-only", "--set", "Kp=0"], "Kp"),  # the analysis's ValueError: no loop
    (["analyze", "--controller", "foo"], "--controller"),
    (["analyze", "--set", "Kp_pos=false"], "Kp_pos"),
    (["control", "--controller", "foo"], "--controller"),
    (["control", "--driver", "foo"], "--driver"),
    (["control", "--speed", "abc"], "--speed"),
    (["control", "--speed", "nan"], "--speed"),
    (["control", "--speed", "-1"], "--speed"),
    (["control", "--driver", "testbed"], "--testbed-addr"),
    (["control", "--driver", "testbed", "--testbed-addr", "localhost:99999"], "--testbed-addr"),
    (["control", "--testbed-timeout-ms", "0"], "--testbed-timeout-ms"),
    (["control", "--spin-us", "451"], "--spin-us"),
    (["serve", "--headless", "--spin-us", "-1"], "--spin-us"),
    (["control", "--duration", "nan"], "--duration"),
    (["control", "--seed", "-5"], "--seed"),
    (["control", "--name", "../x"], "--name"),
    (["record", "--name", "a/b"], "--name"),
    (["record", "--data-dir", FILE], "--data-dir"),
    (["report", "--out", FILE], "--out"),
    (["report", "--seed", "nan"], "--seed"),
    (["runs", "show", "nope"], "run_id"),
    (["runs", "export", "nope"], "run_id"),
    (["runs", "list", "--limit", "0"], "--limit"),
    (["runs", "list", "--limit", "abc"], "--limit"),
    (["runs", "--data-dir", FILE, "list"], "--data-dir"),
    (["runs", "list", "--data-dir", FILE], "--data-dir"),
    (["bench", "sim", "--runs", "0"], "--runs"),
    (["bench", "loop", "--seconds", "nan"], "--seconds"),
    (["bench", "loop", "--seconds", "0"], "--seconds"),
    (["bench", "loop", "--readers", "-1"], "--readers"),
    (["bench", "loop", "--driver", "testbed", "--testbed-addr", "nohost"], "--testbed-addr"),  # none: its emulator
    (["bench", "loop", "--controller", "foo"], "--controller"),
    (["bench", "adaptive", "--spread", "nan"], "--spread"),
    (["bench", "sweep", "--points", "0"], "--points"),
    (["bench", "api", "--clients", "0"], "--clients"),
    (["bench", "api", "--seconds", "inf"], "--seconds"),
    (["sweep", "--grid", "Kp_pos=1:2:2", "--workers", "0"], "--workers"),
    (["sweep", "--grid", "Kp_pos=1:2:2", "--random", "0"], "--random"),
    (["sweep", "--grid", "Kp_pos=1:2:2", "--seed", "-1"], "--seed"),
    (["sweep", "--grid", "Kp_pos=1:2:2", "--executor", "foo"], "--executor"),
    (["sweep", "--grid", "Kp_pos=1:2:2", "--plan", "critical-gain"], "--plan"),
    (["sweep", "--grid", "Kp_pos=1:2:2", "--executor", "dask://h:99999"], "--executor"),
    (["sweep", "--grid", "Kp_pos=1:2:1000", "--grid", "J=0.01:0.02:1000"], "100000"),
    (["sweep", "--grid", "Kp_pos=1:2:2", "--random", "100001"], "--random"),
    (["robustness", "--plan", "critical-gain"], "--plan"),
    (["robustness", "--x", "J=0.01:0.02:1000", "--y", "T_C=0.1:0.2:1000"], "100000"),
    (["tune", "--executor", "dask://h:0"], "--executor"),
    (["sweep", "--grid", "Kp_pos=nan:2:2"], "grid"),
    (["sweep", "--grid", "Kp_pos=1:2:2", "--set", "Kd_pos=true"], "Kd_pos"),
    (["sweep", "--grid", "Kp_pos=1:2:2", "--id", "../x"], "--id"),
    (["sweep", "--grid", "Kp_pos=1:2:2", "--plan-set", "duration_s=0.5", "--sort", "bogus"], "--sort"),
    ([*SMALL_MAP, "--metric", "bogus"], "--metric"),
    ([*SMALL_MAP, "--out", FILE], "--out"),
    (["robustness", "--workers", "0"], "--workers"),
    (["tune", "--budget", "1"], "--budget"),
    (["tune", "--spread", "nan"], "--spread"),
    (["tune", "--min-damping", "1"], "--min-damping"),
    (["tune", "--seed", "-1"], "--seed"),
    (["tune", "--controller", "torque"], "--controller"),
    (["serve", "--speed", "abc"], "--speed"),
    (["serve", "--driver", "foo"], "--driver"),
    (["serve", "--plant", "drift_B_pct=200"], "drift_B_pct"),
    (["run", "--driver", "mock", "--plant", "J=0.01"], "only the simulator"),
    (["serve", "--name", "../x"], "--name"),
    (["serve", "--headless", "--data-dir", FILE], "--data-dir"),
    (["run", "--driver", "testbed", "--testbed-addr", "nohost"], "--testbed-addr"),
    (["run", "--name", ""], "--name"),
    (["viewer", "--port", "70000"], "--port"),
    (["viewer", "--rate-hz", "nan"], "--rate-hz"),
    (["viewer", "--segment", "../x"], "--segment"),
    (["emulate-testbed", "--port", "abc"], "--port"),
    (["-v", "emulate-testbed", "--bogus"], "--bogus"),
    (["emulate-testbed", "--port", "70000"], "--port"),
    (["emulate-testbed", "--port", "-1"], "--port"),
    (["emulate-testbed", "--drop-rate", "1.5"], "--drop-rate"),
    (["emulate-testbed", "--reorder-rate", "nan"], "--reorder-rate"),
    (["emulate-testbed", "--delay-ms", "1e400"], "--delay-ms"),
    (["emulate-testbed", "--cmd-timeout-ms", "0"], "--cmd-timeout-ms"),
    (["emulate-testbed", "--die-at", "-1"], "--die-at"),
    (["emulate-testbed", "--seed", "-3"], "--seed"),
    (["emulate-testbed", "--duration", "0"], "--duration"),
    (["emulate-testbed", "--port-file", FILE + "/sub/port"], "--port-file"),
    (["emulate-testbed", "--host", "192.0.2.1", "--port", "0"], "cannot listen on UDP 192.0.2.1:0"),
    (["emulate-testbed", "--host", "no-such-host.invalid", "--port", "0"], "--host"),
    (["experiment", "sine", "--controller", "pid", "--set", "Kp=abc"], "Kp"),
    (["experiment", "sine", "--controller", "pid", "--set", "Kp=nan"], "Kp"),
    (["experiment", "sine", "--controller", "pid", "--set", "Ki=inf"], "Ki"),
    (["experiment", "sine", "--duration", "-3"], "duration_s"),
    (["experiment", "sine", "--set", "colour=red"], "colour"),
    (["experiment", "sine", "--plant", "J=-1"], "J"),
    (["experiment", "sine", "--plant", "mass=2"], "mass"),
    (["experiment", "torque-step", "--controller", "pid-zn"], "--controller"),
    (["analyze", "--controller", "pid", "--set", "Kd=-0.1"], "Kd"),
]


@pytest.fixture
def sandbox(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A working directory with one regular file, SOFTARM_DATA_DIR pointing at a missing directory."""
    for key in list(os.environ):
        if key.startswith("SOFTARM_"):
            monkeypatch.delenv(key)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SOFTARM_DATA_DIR", str(tmp_path / "data"))
    (tmp_path / "a-file").write_text("not a directory\n")
    trap_the_work(monkeypatch)
    return tmp_path


def _listing(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


@pytest.mark.parametrize(("argv", "named"), BAD_INPUT, ids=[" ".join(a) or "(nothing)" for a, _ in BAD_INPUT])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(
    argv: list[str], named: str, sandbox: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [a.replace(FILE, str(sandbox / "a-file")) for a in argv]
    before = _listing(sandbox)
    code = main(argv)
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("softarm: error: "), err
    assert named in lines[0], lines[0]
    assert "Traceback" not in err and out == ""
    assert _listing(sandbox) == before  # nothing written: not a run file, not an empty catalog


def test_every_help_of_every_level(capsys: pytest.CaptureFixture[str]) -> None:
    """Each command and subcommand, found from the parser: --help exits 0 with a clean text."""
    paths = [(), *build_commands().paths()]
    assert ("bench", "api") in paths and ("runs", "export") in paths and ("emulate-testbed",) in paths
    for path in paths:
        code = main([*path, "--help"])
        out, err = capsys.readouterr()
        shown = " ".join(path)
        assert code == 0, (shown, err)
        assert out.startswith(f"usage: softarm {shown}".rstrip()), (shown, out[:80])
        for leftover in ("{'", "%(", "%%", "option_strings", "Traceback"):
            assert leftover not in out, (shown, leftover)
        assert err == "", (shown, err)
        listed = [p[-1] for p in paths if p and p[:-1] == path]  # its subcommands, each with its help line
        assert all(f"\n    {name} " in out or f"\n    {name}\n" in out for name in listed), (shown, out)
        assert not listed or "\ncommands:\n" in out, (shown, out)


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["serve", "--headless", "--name", "../x"], "--name"),
        (["control", "--controller", "foo"], "--controller"),
    ],
)
def test_bad_input_as_a_real_process(argv: list[str], named: str, tmp_path: Path) -> None:
    """The installed command (the supervisor's, the loop's): one line on stderr, nothing on stdout
    (no panel URL), nothing written. Every other case runs in-process above."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("SOFTARM_")}
    env |= {"SOFTARM_DATA_DIR": str(tmp_path / "data"), "SOFTARM_PORT": "19201", "SOFTARM_SEGMENT": "h2-nobody"}
    r = subprocess.run([SOFTARM, *argv], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("softarm: error: ") and named in r.stderr
    assert r.stdout == ""
    assert not any(tmp_path.iterdir())


def test_a_reader_that_closes_the_pipe_ends_the_command_quietly(tmp_path: Path) -> None:
    """`softarm runs show ID | head`: the reader is gone before the output; no BrokenPipeError.

    Both writers: the tables (rich) and --json."""
    run_id = run_experiment(StepPlan(duration_s=0.5), "pi-mbpi", data_dir=tmp_path).run_id
    env = {**os.environ, "SOFTARM_DATA_DIR": str(tmp_path)}
    for argv in (["runs", "show", run_id], ["runs", "list", "--json"]):
        read, write = os.pipe()
        os.close(read)  # the reader went away
        try:
            r = subprocess.run([SOFTARM, *argv], stdout=write, stderr=subprocess.PIPE, text=True, env=env, timeout=120)
        finally:
            os.close(write)
        assert r.returncode == 141, (argv, r.stderr)
        assert r.stderr == "", (argv, r.stderr)


def test_the_readmes_relay_runs_and_open_loop_is_catalogued_as_off(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """`softarm experiment relay --controller pid` (the README's), and open-loop-step under "off"."""
    monkeypatch.chdir(tmp_path)  # no .env
    monkeypatch.setenv("SOFTARM_DATA_DIR", str(tmp_path))
    assert main(["experiment", "relay", "--controller", "pid", "--set", "duration_s=3"]) == 0
    out = capsys.readouterr().out
    assert "K_crit" in out and "zn_pid Kp" in out
    assert main(["experiment", "open-loop-step", "--json"]) == 0
    assert main(["runs", "list", "--plan", "open-loop-step", "--json"]) == 0
    listed = capsys.readouterr().out.splitlines()[-1]
    assert '"controller":"off"' in listed


def test_run_and_serve_pass_the_simulators_rig_to_their_control_process(monkeypatch, tmp_path, capsys) -> None:
    """`softarm serve --plant drift_B_pct=-20` (a warming muscle, live): the control child gets the
    same --plant (and a --plant-file by its absolute path)."""
    import uuid

    from app.rt import procman
    from backend.cli import main

    seen: dict[str, list[str]] = {}

    def run(self: procman.Supervisor) -> None:  # what it would start; and the claim given back, as run() does
        seen.update({c.name: c.argv for c in self.children})
        self.release()

    monkeypatch.setattr(procman.Supervisor, "run", run)
    rig = tmp_path / "rig.json"
    rig.write_text('{"B": 180.0}')
    monkeypatch.chdir(tmp_path)
    argv = ["serve", "--headless", "--no-rt", "--name", f"plant-{uuid.uuid4().hex[:6]}", "--data-dir", str(tmp_path),
            "--plant-file", "rig.json", "--plant", "drift_B_pct=-20", "--plant", "drift_s=60"]  # fmt: skip
    assert main(argv) == 0
    capsys.readouterr()
    control = seen["control"]
    i = control.index("--plant-file")
    assert control[i + 1] == str(rig) and control[-4:] == ["--plant", "drift_B_pct=-20", "--plant", "drift_s=60"]


def test_the_emulator_on_a_port_in_use_is_one_line(sandbox: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A port another process holds: the emulator says which and why, exit 2, and serves nothing."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        code = main(["emulate-testbed", "--port", str(port), "--duration", "1"])
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    assert err == f"softarm: error: --host, --port: cannot listen on UDP 127.0.0.1:{port} (Address already in use)\n"


def test_serve_on_a_testbed_nobody_answers_says_where_it_looked_and_prints_no_url(tmp_path: Path) -> None:
    """`softarm serve --driver testbed` with no device: one line naming the address (exit 2), and the
    panel's URL is never printed (it is printed only once the server answers)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:  # a UDP port nobody reads
        sock.bind(("127.0.0.1", 0))
        addr = f"127.0.0.1:{sock.getsockname()[1]}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("SOFTARM_")}
    env |= {"SOFTARM_DATA_DIR": str(tmp_path / "data"), "SOFTARM_PORT": str(free_port()),
            "SOFTARM_SEGMENT": f"nobody-{os.getpid()}"}  # fmt: skip
    r = subprocess.run([SOFTARM, "serve", "--headless", "--no-rt", "--driver", "testbed", "--testbed-addr", addr],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)  # fmt: skip
    assert r.returncode == 2, r.stderr
    assert r.stdout == ""
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("softarm: error: control did not start"), r.stderr
    assert f"driver testbed: no testbed answers at {addr} (" in lines[0] and lines[0].count("softarm: error") == 1


def test_what_would_pass_in_silence_gets_a_note(sandbox: Path, monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    """A misspelt setting in .env, and a controller a plan does not run: the command runs, and says so."""
    from app.experiments import service

    (sandbox / ".env").write_text("SOFTARM_PROT=9000\nSOFTARM_TOKEN=a-token-of-sorts\nSOFTARM_COLOUR=red\n")
    assert main(["runs", "list", "--json"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == ["softarm: note: .env: SOFTARM_PROT is not a softarm setting, and is ignored "
                   "(did you mean SOFTARM_PORT?)",
                   "softarm: note: .env: SOFTARM_COLOUR is not a softarm setting, and is ignored; the settings "
                   "are listed in .env.example"]  # fmt: skip
    (sandbox / ".env").unlink()
    monkeypatch.setattr(service, "run_experiment", lambda *a, **k: pytest.skip("reached the run"))  # no work
    with pytest.raises(pytest.skip.Exception):
        main(["experiment", "pcu-steps", "--controller", "pid", "--no-save"])
    assert capsys.readouterr().err == (
        "softarm: note: pcu-steps drives the valves itself and runs no controller: "
        "--controller pid is not used (the run is catalogued under off)\n"
    )


def test_long_work_into_a_pipe_leaves_stderr_clean(tmp_path: Path) -> None:
    """The progress bar is drawn on a terminal only: into a pipe or a file it once left an empty line."""
    env = {**os.environ, "SOFTARM_DATA_DIR": str(tmp_path)}
    r = subprocess.run([SOFTARM, "sweep", "--grid", "Kp_pos=8:12:2", "--plan-set", "duration_s=0.5", "--workers", "1"],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)  # fmt: skip
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert "2 points" in r.stdout
