"""The `softarm` command line: experiments, analysis, the paper's report, runs, benchmarks, studies.

The contract scripts rely on: `--json` prints exactly one JSON object on stdout; bad input
exits with status 2 and one line on stderr (`softarm: error: …`) naming the field and what is
allowed, having written nothing; no command ends in a traceback (an unexpected error is one
line too, exit status 1, with the traceback under -v).

Each command group is a module with `register(commands)`; `main` takes the groups, so the
server's commands (backend/cli.py, which may import app/) join through the same seam and the
entry point stays `backend.cli:main`.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import traceback
from collections.abc import Sequence
from typing import NoReturn

from app.cli import (
    bench,
    calibrate,
    calibrations,
    common,
    experiment,
    identify,
    operator,
    queue,
    report,
    rigs,
    rt,
    runs,
    studies,
    tune,
)
from app.cli.common import PROG, Commands, Parser, Register
from app.errors import UsageError

GROUPS: tuple[Register, ...] = (
    rigs.register,
    experiment.register,
    rt.register,
    report.register,
    runs.register,
    bench.register,
    studies.register,
    tune.register,
    identify.register,
    calibrations.register,
    calibrate.register,
    queue.register,
    operator.register,
)
"""app/'s command groups, in the order `softarm --help` lists them (bench before what adds to it)."""

EXIT_USAGE = 2
EXIT_INTERNAL = 1
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports Ctrl-C
EXIT_PIPE_CLOSED = 141  # 128 + SIGPIPE: the reader went away (`softarm runs list | head`)


def build_commands(groups: Sequence[Register] = GROUPS) -> Commands:
    """The parser with every group's commands registered (`.parser`; `.paths()` lists them)."""
    p = Parser(prog=PROG, description=(__doc__ or "").splitlines()[0])
    p.add_argument("-v", "--verbose", action="store_true", help="log progress and details; tracebacks of errors")
    commands = Commands(p)
    for register in groups:
        register(commands)
    return commands


def build_parser(groups: Sequence[Register] = GROUPS) -> argparse.ArgumentParser:
    return build_commands(groups).parser


def _stderr_line(text: str) -> None:
    sys.stderr.write(f"{PROG}: {' '.join(text.split())}\n")
    sys.stderr.flush()


def _note_unknown_settings() -> None:
    """A SOFTARM_* key of `.env` that is no setting: one note each (it would be ignored in silence)."""
    if not os.path.isfile(".env"):  # the usual case, without importing the settings' loader (0.1 s)
        return
    from app.settings import unknown_dotenv_keys

    for key, meant in unknown_dotenv_keys():
        common.note(f".env: {key} is not a softarm setting, and is ignored" + (f" (did you mean {meant}?)" if meant
                    else "; the settings are listed in .env.example"))  # fmt: skip


def _quiet_stdout() -> None:
    """The reader of stdout is gone: send what is left to /dev/null, so that exit does not complain."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout without a file descriptor (a test's capture)
        pass
    finally:
        os.close(devnull)


def _usage_error(message: str) -> NoReturn:
    raise UsageError(message)


def _run(argv: list[str], groups: Sequence[Register]) -> int:
    first = next((i for i, a in enumerate(argv) if a not in ("-v", "--verbose")), len(argv))
    if argv[first : first + 1] == ["emulate-testbed"]:  # its own options, parsed by the emulator
        from app.cli.experiment import plant_from
        from drivers.testbed import emulator

        parser = emulator.build_parser(parents=[common.PLANT])
        parser.error = _usage_error  # type: ignore[method-assign]  # one line, as every softarm command
        args = parser.parse_args(argv[first + 1 :])
        try:
            return emulator.serve(args, plant_from(args.plant, args.plant_file))
        except emulator.EmulatorStartError as exc:  # an address it cannot bind: one line, as a usage error
            raise UsageError(str(exc)) from None
    args = build_parser(groups).parse_args(argv)
    _note_unknown_settings()
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    code = int(args.func(args))
    sys.stdout.flush()  # a closed pipe is noticed here, not at exit
    return code


def main(argv: Sequence[str] | None = None, groups: Sequence[Register] = GROUPS) -> int:
    """Run one command; every way it can end is an exit status, never a traceback (unless -v)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    verbose = any(a in ("-v", "--verbose") for a in argv[: argv.index("--") if "--" in argv else len(argv)])
    try:
        return _run(argv, groups)
    except UsageError as exc:
        _stderr_line(f"error: {exc}")
        return EXIT_USAGE
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        _quiet_stdout()
        return EXIT_PIPE_CLOSED
    except SystemExit as exc:  # --help, and the emulator's own parser
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else EXIT_USAGE)
    except Exception as exc:
        if verbose:
            traceback.print_exc()
        _stderr_line(f"internal error: {type(exc).__name__}: {exc} (run with -v for the traceback)")
        return EXIT_INTERNAL
