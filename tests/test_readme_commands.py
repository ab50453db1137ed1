"""Every `softarm` command the README shows is one the CLI takes: it parses with the real parser
(its subcommand, every option and choice), and no unquoted `<` or `>` turns part of it into a
shell redirect. `[…]` in a line marks what may be left out: the line must parse without it.
"""

from __future__ import annotations

import argparse
import re
import shlex
from typing import NoReturn

import pytest

from app.cli import common
from backend.cli import build_parser
from drivers.testbed.emulator import build_parser as emulator_parser
from tests.readme import shell_lines


class RefusedError(Exception):
    """argparse's error, raised instead of exiting."""


def _refuse(message: str) -> NoReturn:
    raise RefusedError(message)


def _commands() -> list[str]:
    return [line for line in shell_lines() if line.startswith("softarm ")]


def _tokens(line: str) -> list[str]:
    """The words of `line` as the shell splits them, its comment dropped, up to a pipe."""
    lex = shlex.shlex(re.sub(r"\[[^\]]*\]", "", line), posix=True, punctuation_chars=True)
    lex.whitespace_split = True
    lex.commenters = "#"
    words = list(lex)
    redirects = [w for w in words if w in ("<", ">", ">>", "<<", "<>")]
    assert not redirects, f"{line!r}: the shell reads {redirects[0]!r} as a redirect (quote the word)"
    return words[: words.index("|")] if "|" in words else words


def _strict(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.error = _refuse  # type: ignore[method-assign]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                _strict(sub)
    return parser


def test_the_readme_shows_commands() -> None:
    assert len(_commands()) > 40  # the extraction finds them (a change of the README's fences would not)


@pytest.mark.parametrize("line", _commands())
def test_every_command_the_readme_shows_parses(line: str) -> None:
    argv = _tokens(line)[1:]
    if argv[:1] == ["emulate-testbed"]:
        parser = _strict(emulator_parser(parents=[common.PLANT]))
        argv = argv[1:]
    else:
        parser = _strict(build_parser())
    try:
        parser.parse_args(argv)
    except RefusedError as exc:
        pytest.fail(f"{line!r}: {exc}")
