"""``tldr-gym --help`` and every subcommand's help import neither torch nor Numba: the parser
reads the registries' names only (the heavy imports happen where a command runs)."""

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = """
import contextlib, io, sys
from tldr_gym.cli import build_parser, main

commands = list(build_parser()._subparsers._group_actions[0].choices)
for argv in (["--help"], *([c, "--help"] for c in commands)):
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
        main(argv)
    assert "usage: tldr-gym" in out.getvalue(), argv
print(len(commands), " ".join(sorted(m for m in ("torch", "numba", "optuna", "matplotlib") if m in sys.modules)))
"""


def test_help_imports_no_torch_nor_numba():
    done = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300, check=True)
    n_commands, _, heavy = done.stdout.strip().partition(" ")
    assert int(n_commands) >= 10  # every subcommand's help was printed
    assert heavy == "", f"building the parser imported {heavy}"


def test_the_console_script_prints_the_help():
    script = Path(sys.executable).with_name("tldr-gym")
    if not script.is_file():
        pytest.skip(f"no console script beside {sys.executable} (the package is not installed)")
    done = subprocess.run([str(script), "evaluate", "--help"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and "usage: tldr-gym evaluate" in done.stdout and "--checkpoints" in done.stdout
