"""What a benchmark's results record about where they ran, and how they are written: the JSON and,
beside it (``.md``), its table. Shared by the scripts in this folder (``python benchmarks/X.py``
puts the folder on the import path)."""

from __future__ import annotations

import platform
import subprocess
from pathlib import Path
from typing import Any

from tldr_gym.outputs import write_json, write_text


def provenance() -> dict[str, str]:
    """``commit`` (the short hash of HEAD) and ``machine`` (the processor, else the architecture)."""
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    return {"commit": commit, "machine": platform.processor() or platform.machine()}


def write_results(out: str | Path, doc: dict[str, Any], table: str) -> None:
    """``doc`` to the JSON file ``out`` and ``table`` to the Markdown file beside it, each atomically."""
    write_json(out, doc)
    write_text(Path(out).with_suffix(".md"), table + "\n")
