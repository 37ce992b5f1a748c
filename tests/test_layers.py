"""The layer contract (``.importlinter``, run by ``make lint``) holds, and it is not vacuous: on a
copy of the package, one upward import or one import cycle breaks it."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")


def lint(package_parent: Path) -> subprocess.CompletedProcess:
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": str(package_parent), "HOME": str(package_parent)}
    return subprocess.run(
        [str(LINT), "--no-cache", "--config", str(ROOT / ".importlinter")],
        cwd=package_parent,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture
def package_copy(tmp_path: Path) -> Path:
    shutil.copytree(
        ROOT / "tldr_gym", tmp_path / "tldr_gym", ignore=shutil.ignore_patterns("*.safetensors", "__pycache__")
    )
    return tmp_path


def add_line(path: Path, line: str) -> None:
    path.write_text(path.read_text() + f"\n\ndef _added():\n    {line}\n")


def test_the_package_keeps_its_layers():
    result = lint(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "2 kept, 0 broken" in result.stdout


def test_an_upward_import_breaks_the_layers(package_copy):
    # even inside a function: a lazy import is a dependency too
    add_line(package_copy / "tldr_gym" / "physics" / "system.py", "from tldr_gym.policies.methods import make_policy")
    result = lint(package_copy)
    assert result.returncode != 0
    assert "tldr_gym.physics is not allowed to import tldr_gym.policies" in result.stdout


def test_a_cycle_inside_a_layer_breaks_the_acyclic_contract(package_copy):
    # meta.checkpoints imports meta.registry; the reverse closes a cycle the layers cannot see
    add_line(package_copy / "tldr_gym" / "meta" / "registry.py", "from tldr_gym.meta.checkpoints import read_header")
    result = lint(package_copy)
    assert result.returncode != 0
    assert "No import cycles between the modules of any package BROKEN" in result.stdout
    assert "Layers: each imports only from those below it KEPT" in result.stdout
