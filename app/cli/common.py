"""What every `softarm` command shares: the command tree, bad input, numbers, KEY=VALUE, output.

- Bad input is `app.errors.UsageError`; `app.cli.main` prints it as one line
  (`softarm: error: …`) and exits with status 2. The parser raises it too, so an unknown
  option or a number out of range reads the same as a refused gain.
- Every numeric option has a range (`Number`) and says it in its help; non-finite values
  ('nan', 'inf', '1e400') are refused everywhere.
- `emit_json` is the one JSON printer (`allow_nan=False`; a non-finite number is null);
  tables and lines go to stdout, progress to stderr, so `--json` stays one object.
- Options several commands take are parent parsers (`JSON`, `DATA_DIR`, `SEED`, …).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn, Protocol, TypeVar

from app.bounds import Bounds
from app.errors import UsageError, json_safe
from app.names import MAX_DURATION_S, MIN_DURATION_S, PRESET_NAMES
from app.studies.choices import EXECUTOR_RULE, MAX_POINTS, parse_executor

if TYPE_CHECKING:  # the parser is built without these (numpy, pydantic, rich: 0.3 s of imports)
    from pydantic import BaseModel
    from rich.console import Console
    from rich.progress import Progress

PROG = "softarm"
SEED_MAX = 2**32 - 1
M = TypeVar("M", bound="BaseModel")


# -- the command tree -------------------------------------------------------------------------


class Parser(argparse.ArgumentParser):
    """argparse whose errors are UsageErrors (one line, status 2, no usage dump)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


class _AddParser(Protocol):
    """What `ArgumentParser.add_subparsers()` returns, as far as the command tree uses it."""

    def add_parser(self, name: str, **kwargs: Any) -> argparse.ArgumentParser: ...


class Commands:
    """The `softarm` subcommands as each group registers them, by path ("bench sweep").

    Each command group has a `register(commands)`; a group with subcommands of its own
    (`runs`, `bench`) is made with `add_group`, and any later group may add to it by path.
    """

    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self.parser = parser
        top = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=Parser,
                                    title="commands")  # fmt: skip
        self._subs: dict[tuple[str, ...], _AddParser] = {(): top}
        self._paths: list[tuple[str, ...]] = []

    def add(self, path: str, help: str, **kwargs: Any) -> argparse.ArgumentParser:
        """The command at `path` (its group made first), with `help` in the listing and as its description."""
        *group, name = path.split()
        if tuple(group) not in self._subs:
            raise KeyError(f"{' '.join(group)}: no such command group (register it first)")
        # The listing %-formats help (argparse), the description is printed as it is.
        kwargs.setdefault("description", help)
        p = self._subs[tuple(group)].add_parser(name, help=help.replace("%", "%%"), **kwargs)
        self._paths.append((*group, name))
        return p

    def add_group(self, path: str, help: str, required: bool = True, **kwargs: Any) -> argparse.ArgumentParser:
        """A command whose own subcommands are added at `path SUBCOMMAND` (not `required`: the
        command alone runs its own `func`, e.g. `softarm rigs` lists)."""
        p = self.add(path, help, **kwargs)
        dest = "_".join(path.split()) + "_command"
        self._subs[tuple(path.split())] = p.add_subparsers(
            dest=dest, required=required, metavar="COMMAND", parser_class=Parser, title="commands"
        )
        return p

    def paths(self) -> list[tuple[str, ...]]:
        """Every command and subcommand, in the order registered (for --help walks)."""
        return list(self._paths)


Register = Callable[[Commands], None]


# -- numbers ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Number(Bounds):
    """An argparse `type`: an integer or a finite number within a range, refused in one line otherwise."""

    unit: str = ""
    note: str = ""
    text: str = ""  # says it all, instead of the generated description

    def describe(self, unit: str = "", note: str = "") -> str:
        """What is allowed, e.g. 'an integer from 0 to 4294967295' or 'a number > 0 and ≤ 3600 s'."""
        return self.text or super().describe(unit or self.unit, note or self.note)

    def __call__(self, text: str) -> float:
        try:
            value: float = int(text, 10) if self.integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{self.describe()} (got {text!r})") from None
        if not math.isfinite(value) or not self.contains(value):
            raise argparse.ArgumentTypeError(f"{self.describe()} (got {text!r})")
        return value


def number_help(help: str, kind: Number, default: Any = None) -> str:
    """`help` with the range (and the default) appended, %-escaped for argparse."""
    extra = kind.describe() + (f"; default {default}" if default is not None else "")
    return f"{help} ({extra})".replace("%", "%%") if help else extra.replace("%", "%%")


def add_number(
    p: argparse.ArgumentParser, flag: str, kind: Number, default: Any = None, help: str = "", **kwargs: Any
) -> None:
    """An option taking a number within `kind`'s range; the help says the range."""
    p.add_argument(flag, type=kind, default=default, help=number_help(help, kind, default), **kwargs)


SEED = Number(0, SEED_MAX, integer=True)
COUNT = Number(1, 1_000_000, integer=True)
POINTS = Number(1, MAX_POINTS, integer=True)
WORKERS = Number(1, 256, integer=True)
DURATION = Number(MIN_DURATION_S, MAX_DURATION_S,
                  text=f"a number of seconds from {MIN_DURATION_S:g} (one tick of the 200 Hz outer loop) "
                       f"to {MAX_DURATION_S:g}")  # fmt: skip
FINITE = Number()


def executor(text: str) -> str:
    """An argparse `type`: `local` or `dask://HOST:PORT` (the studies' one rule, parse_executor)."""
    try:
        parse_executor(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{EXECUTOR_RULE} (got {text[:60]!r})") from None
    return text


# -- parent parsers: the options several commands share --------------------------------------


def _parent() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(add_help=False)


JSON = _parent()
JSON.add_argument("--json", action="store_true", help="print one JSON object on stdout")

DATA_DIR_HELP = "data directory (default: $SOFTARM_DATA_DIR or ./data; created when missing)"
DATA_DIR = _parent()
DATA_DIR.add_argument("--data-dir", default=None, metavar="DIR", help=DATA_DIR_HELP)

SEED_PARENT = _parent()
add_number(SEED_PARENT, "--seed", SEED, 0, "random seed (same seed, same result)")

CONTROLLER = _parent()
CONTROLLER.add_argument("--controller", default="pi-mbpi", choices=PRESET_NAMES, metavar="NAME",
                        help=f"one of: {', '.join(PRESET_NAMES)}")  # fmt: skip

SET = _parent()
SET.add_argument("--set", action="append", metavar="KEY=VALUE", help="a gain (or a plan field, where a plan runs)")

PLANT = _parent()
PLANT.add_argument("--plant", action="append", metavar="KEY=VALUE", help="a simulator parameter (A, B, J, T_C, …)")
PLANT.add_argument("--plant-file", default=None, metavar="FILE",
                   help="a JSON object of simulator parameters (a rig the controller is not told about); "
                        "--plant overrides its keys")  # fmt: skip

MODEL = _parent()
MODEL.add_argument("--model", action="append", metavar="KEY=VALUE", help="the controller's model (eq. 3)")

PLAN_SET = _parent()
PLAN_SET.add_argument("--plan-set", action="append", metavar="KEY=VALUE", help="a plan field, e.g. duration_s=5")

EXECUTOR = _parent()
EXECUTOR.add_argument("--executor", default="local", type=executor, help="local (every core) or dask://HOST:PORT")
add_number(EXECUTOR, "--workers", WORKERS, None, "local: processes (default: one per core)")


# -- KEY=VALUE and the models they fill -------------------------------------------------------


def _check_value(key: str, raw: str, value: Any) -> None:
    """A value may be a number, a string, or a list or object of them (a path's waypoints); never a
    bool, null or non-finite."""
    if isinstance(value, bool) or value is None:
        raise UsageError(f"{key}: {raw!r} is not a value here (true, false and null are not numbers)")
    if isinstance(value, float) and not math.isfinite(value):
        raise UsageError(f"{key}: must be a finite number (got {raw!r})")
    if isinstance(value, list):
        for v in value:
            _check_value(key, raw, v)
    elif isinstance(value, dict):
        for v in value.values():
            _check_value(key, raw, v)


def _non_finite_text(raw: str) -> bool:
    try:
        return not math.isfinite(float(raw))
    except ValueError:
        return False


def parse_assignments(items: Sequence[str] | None, option: str) -> dict[str, Any]:
    """KEY=VALUE pairs; a VALUE that parses as JSON (numbers, lists) is taken as such, else as text.

    true/false/null and non-finite numbers ('nan', 'inf', '1e400') are refused, naming the key.
    """
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"{option} {item!r}: expected KEY=VALUE")
        try:
            value: Any = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
            if _non_finite_text(raw):  # 'nan', 'inf': float() takes them, JSON does not
                raise UsageError(f"{key}: must be a finite number (got {raw!r})") from None
        _check_value(key, raw, value)
        if key in out:
            raise UsageError(f"{option} {key}: given twice")
        out[key] = value
    return out


def read_json_object(given: str, option: str) -> dict[str, Any]:
    """A file holding one JSON object (numbers strict: NaN and Infinity refused); UsageError naming option."""

    def refuse(name: str) -> Any:
        raise ValueError(f"{name} is not a number JSON allows")

    path = Path(given).expanduser()
    try:
        doc = json.loads(path.read_text(encoding="utf-8"), parse_constant=refuse)
    except OSError as exc:
        raise UsageError(f"{option}: cannot read {path} ({exc.strerror or exc})") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise UsageError(f"{option}: {path} is not a JSON object ({exc})") from None
    if not isinstance(doc, dict):
        raise UsageError(f"{option}: {path} holds a JSON {type(doc).__name__}, not an object of KEY: VALUE")
    return doc


def validate_model(model: type[M], values: dict[str, Any], option: str) -> M:
    """`values` as `model`; UsageError naming an unknown key (and the allowed ones) or the bad field."""
    from pydantic import ValidationError

    from app.errors import validation_message

    unknown = sorted(set(values) - set(model.model_fields))
    if unknown:
        raise UsageError(f"{option} {unknown[0]}: unknown key; allowed: {', '.join(model.model_fields)}")
    try:
        return model.model_validate(values)
    except ValidationError as exc:
        raise UsageError(validation_message(exc)) from None


def plan_fields(kind: str) -> set[str]:
    """The fields of the plan of `kind` (from the one kind → class table; the parser checked the kind)."""
    from app.experiments.plans import PLAN_CLASSES

    return set(PLAN_CLASSES[kind].model_fields)


def split_settings(controller: str, settings: dict[str, Any], plan_keys: set[str]) -> tuple[dict, dict]:
    """Route --set keys to the controller's gains or to the plan; anything else is an error."""
    from app.control.gains import PRESETS

    gain_fields = set(PRESETS[controller].gains_model.model_fields)
    gains = {k: v for k, v in settings.items() if k in gain_fields}
    plan = {k: v for k, v in settings.items() if k in plan_keys and k not in gain_fields}
    unknown = sorted(set(settings) - set(gains) - set(plan))
    if unknown:
        allowed = sorted(gain_fields | plan_keys - {"kind"})
        raise UsageError(f"--set {unknown[0]}: unknown key for {controller}; allowed: {', '.join(allowed)}")
    return gains, plan


# -- settings and the data directory ---------------------------------------------------------


def data_root(given: str | None, option: str = "--data-dir") -> Path:
    """The data directory: `given` (the option), else the settings' one; checked before anything is written.

    A missing directory is fine (it is created on first write) when its nearest existing parent is a
    writable directory; a path that is a file, or under one, or unwritable is a UsageError.
    """
    name = option if given is not None else "SOFTARM_DATA_DIR"
    from app.settings import load_settings  # pydantic-settings: for the commands that read the settings

    path = Path(given).expanduser().resolve() if given is not None else load_settings().data_root
    if path.exists() and not path.is_dir():
        raise UsageError(f"{name}: {path} is a file, not a directory")
    existing = path
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(f"{name}: {path} lies under the file {existing}")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"{name}: {existing} is not writable")
    _probe(existing, name, path)
    return path


def _probe(directory: Path, name: str, wanted: Path) -> None:
    """Make and remove a directory in `directory`: root passes every access check, but /proc, /sys or
    a read-only mount refuse the write itself, which must be said now, not by the first run file."""
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".softarm-probe-", dir=directory))
    except OSError as exc:
        where = f"{directory} (the nearest existing directory of {wanted})" if directory != wanted else str(directory)
        raise UsageError(f"{name}: cannot write in {where}: {exc.strerror or exc}") from None


def new_file(given: str, option: str = "--out") -> Path:
    """A file to create: it must not exist (nothing is overwritten) and its directory must."""
    path = Path(given).expanduser().resolve()
    if path.is_dir():
        raise UsageError(f"{option}: {path} is a directory; give a file name")
    if path.exists():
        raise UsageError(f"{option}: {path} exists; softarm overwrites no file (remove it or choose another)")
    if not path.parent.is_dir():
        raise UsageError(f"{option}: no directory {path.parent}")
    if not os.access(path.parent, os.W_OK | os.X_OK):
        raise UsageError(f"{option}: {path.parent} is not writable")
    return path


# -- output ----------------------------------------------------------------------------------


def emit_json(obj: Any, indent: int | None = None) -> None:
    """The one JSON printer: one object on stdout, `allow_nan=False`, flushed.

    Flushed here so that a reader that closed the pipe (`softarm runs show ID | head`) is noticed
    as BrokenPipeError now, which `app.cli.main` ends quietly, not at interpreter exit.
    """
    separators = None if indent else (",", ":")
    sys.stdout.write(json.dumps(json_safe(obj), indent=indent, separators=separators, allow_nan=False) + "\n")
    sys.stdout.flush()


def note(text: str) -> None:
    """`softarm: note: …` on stderr: what softarm did that the command line might not say
    (an option that has no effect here), one line, beside any output."""
    echo_err(f"{PROG}: note: {' '.join(text.split())}")


def echo_err(text: str) -> None:
    """A line on stderr (what went wrong, beside a --json stdout)."""
    print(text, file=sys.stderr, flush=True)


def echo(text: str) -> None:
    """A line of plain output on stdout (the CLI's print)."""
    print(text, flush=True)


@cache
def _console_class() -> type[Console]:
    """rich's console, leaving a closed stdout to `app.cli.main` (rich would exit with status 1);
    made at the first table, so that a command printing none does not import rich."""
    from rich.console import Console

    class _Console(Console):
        def on_broken_pipe(self) -> None:
            self.quiet = True
            raise BrokenPipeError

    return _Console


def console() -> Console:
    """A rich console on stdout, for tables (made per call: stdout may be replaced, e.g. by tests)."""
    return _console_class()(file=sys.stdout)


@contextlib.contextmanager
def steps(title: str, total: int, disable: bool = False) -> Iterator[Callable[[str], None]]:
    """A progress bar on stderr advanced one step per call of what it yields (with the step's name)."""
    with progress_bar(disable) as bar:
        task = bar.add_task(title, total=total)
        yield lambda what: bar.update(task, advance=1, description=what)


def progress_bar(disable: bool) -> Progress:
    """A bar on stderr (stdout stays one JSON object with --json), drawn only on a terminal: into a
    file or a pipe rich has nothing to animate and leaves an empty line where the bar was."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    err = Console(file=sys.stderr)
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                    console=err, transient=True, disable=disable or not err.is_terminal)  # fmt: skip
