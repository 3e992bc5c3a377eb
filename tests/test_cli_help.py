"""Every command and subcommand says what it does, every option what it takes and its
default: ``--help`` is the reference a user on the vehicle has."""

from __future__ import annotations

import argparse
from collections.abc import Iterator

import pytest

from ofpilot.cli import build_parser

SKIPPED = (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction)


def _commands(
    parser: argparse.ArgumentParser, path: tuple[str, ...] = ()
) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    yield " ".join(("ofpilot", *path)), parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _commands(sub, (*path, name))


COMMANDS = dict(_commands(build_parser()))


def _has_default(action: argparse.Action) -> bool:
    """A default worth stating: not absent, not an off switch, not an empty list."""
    d = action.default
    return not (d is None or d is argparse.SUPPRESS or isinstance(d, bool) or d == [])


@pytest.mark.parametrize("command", [c for c in COMMANDS if c != "ofpilot"])
def test_every_command_has_a_description(command: str) -> None:
    assert COMMANDS[command].description, f"{command} --help says nothing of what it does"


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_option_has_help_and_shows_its_default(command: str) -> None:
    parser = COMMANDS[command]
    for action in parser._actions:
        if isinstance(action, SKIPPED):
            continue
        name = "/".join(action.option_strings) or action.dest
        assert action.help, f"{command} {name} has no help"
        if _has_default(action):
            assert "default" in action.help, f"{command} {name}: default {action.default!r} unsaid"


def test_a_default_shows_in_the_help_text(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["sim", "run", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "seed of the start pose and the noise (default 1)" in out
