"""The command line: `--help` without the heavy imports, every command listed as it registers."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

import pytest

from ofpilot.cli import COMMANDS, build_parser, command_in, main

HEAVY = ("numba", "pymavlink", "mavsdk", "ofpilot.sim", "ofpilot.link", "ofpilot.daemon")


def heavy_modules_after(code: str) -> list[str]:
    """The HEAVY modules a fresh interpreter has imported after running ``code``."""
    probe = f"import sys\n{code}\nprint(' '.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=60
    )
    return out.stdout.split()


def test_importing_the_cli_imports_nothing_heavy() -> None:
    assert heavy_modules_after("import ofpilot.cli") == []


@pytest.mark.parametrize("argv", [["--help"], ["config", "--help"], ["calibrate", "--help"]])
def test_help_imports_nothing_heavy(argv: list[str]) -> None:
    code = (
        "import contextlib, io\n"
        "from ofpilot.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    try:\n"
        f"        main({argv!r})\n"
        "    except SystemExit:\n"
        "        pass"
    )
    assert heavy_modules_after(code) == []


def test_the_check_sees_a_heavy_import() -> None:
    assert "numba" in heavy_modules_after("import ofpilot.flow.hs")


def test_every_command_is_listed_with_the_help_its_module_registers() -> None:
    full = build_parser()
    lazy = build_parser(())
    (full_sub,) = (a for a in full._actions if isinstance(a, argparse._SubParsersAction))
    (lazy_sub,) = (a for a in lazy._actions if isinstance(a, argparse._SubParsersAction))
    registered = {c.dest: c.help for c in full_sub._choices_actions}
    listed = {c.dest: c.help for c in lazy_sub._choices_actions}
    assert registered == listed
    assert set(registered) == set(COMMANDS)


def test_help_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert all(name in out for name in COMMANDS)


def test_a_command_parses_in_full_when_named() -> None:
    args = build_parser(("config",)).parse_args(["config", "--json", "x.toml"])
    assert args.json is True
    assert args.func.__module__ == "ofpilot.commands.config"


@pytest.mark.parametrize(
    ("argv", "command"),
    [
        (["config", "x.toml"], "config"),
        (["--log-level", "debug", "run", "--config", "c.toml"], "run"),
        (["--log-json", "fake-autopilot"], "fake-autopilot"),
        (["--version"], None),
        (["sim", "run", "--world", "l-shape"], "sim"),
    ],
)
def test_command_in_argv(argv: list[str], command: str | None) -> None:
    assert command_in(argv) == command


def test_unknown_command_is_an_argparse_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["fly-me"])
    assert e.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_the_command_chooses_numbas_cpu_features_before_numba_loads() -> None:
    # The flow kernels compile for what the command chose (512-bit vectors on an AVX-512 host),
    # as the warm-up does: numba's cache is keyed by the features.
    probe = (
        "import contextlib, io\n"
        "from ofpilot.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        "    main(['config', '--help'])\n"
        "from llvmlite import binding\n"
        "from numba.core import config\n"
        "print(binding.get_host_cpu_features().get('avx512f', False), config.CPU_FEATURES or '')"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_CPU")}
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, env=env
    )
    avx512, _, features = out.stdout.strip().partition(" ")
    assert features.endswith("-prefer-256-bit") if avx512 == "True" else not features
