"""Checkpoints as plain data: tensors in safetensors, everything else in a validated JSON header.

A checkpoint is a directory holding ``model.safetensors`` and ``config.json``. The header names
the method, the problem's dimensions, the rank, the config, the output scale, the training
history, the caller's metadata, the tensors' shapes and the SHA-256 of the tensor file. The
tensor file is written byte for byte by :func:`safetensors_bytes` (sorted names and metadata), so
saving the same model twice gives identical files.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tldr_gym.meta.common import is_int, is_number

CHECKPOINT_FORMAT = "tldr-gym-meta/2"
#: formats this version recognises but refuses (they carry no checksum)
OLD_FORMATS = ("tldr-gym-meta/1",)
TENSORS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
#: fields every header holds (a learner may add its own)
HEADER_FIELDS = (
    "format",
    "method",
    "input_dim",
    "n_outputs",
    "rank",
    "config",
    "output_scale",
    "history",
    "metadata",
    "tensors",
    "tensors_sha256",
)


def checkpoint_files(directory: str | Path) -> tuple[Path, Path, Path]:
    """The checkpoint directory, its ``config.json`` and its ``model.safetensors``."""
    directory = Path(directory)
    if directory.is_file():
        directory = directory.parent
    return directory, directory / CONFIG_FILE, directory / TENSORS_FILE


# -- writing -------------------------------------------------------------------------------------
def safetensors_bytes(tensors: Mapping[str, torch.Tensor], metadata: Mapping[str, str]) -> bytes:
    """A safetensors file of float64 ``tensors``: tensors and metadata in sorted key order."""
    header: dict[str, Any] = {"__metadata__": {k: str(metadata[k]) for k in sorted(metadata)}}
    chunks, offset = [], 0
    for name in sorted(tensors):
        a = np.ascontiguousarray(tensors[name].detach().cpu().to(torch.float64).numpy(), dtype="<f8")
        data = a.tobytes()
        header[name] = {"dtype": "F64", "shape": list(a.shape), "data_offsets": [offset, offset + len(data)]}
        chunks.append(data)
        offset += len(data)
    text = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    return len(text).to_bytes(8, "little") + text + b"".join(chunks)


def write_checkpoint(directory: str | Path, header: Mapping[str, Any], tensors: Mapping[str, torch.Tensor]) -> Path:
    """Write ``tensors`` and ``header`` (which must name its ``method``); returns the directory."""
    from tldr_gym.outputs import write_bytes, write_text

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    data = safetensors_bytes(tensors, {"format": CHECKPOINT_FORMAT, "method": str(header["method"])})
    write_bytes(directory / TENSORS_FILE, data)
    meta = {
        **header,
        "format": CHECKPOINT_FORMAT,
        "tensors": {k: list(tensors[k].shape) for k in sorted(tensors)},
        "tensors_sha256": hashlib.sha256(data).hexdigest(),
    }
    write_text(directory / CONFIG_FILE, json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return directory


# -- one checkpoint per folder ----------------------------------------------------------------
def checkpoint_identity(header: Mapping[str, Any]) -> dict[str, Any]:
    """What defines a checkpoint: an env's model (``tldr-gym train --env``) its method, env and
    training spec; a closed-form system's its method, system, seed and full config."""
    md = header.get("metadata") or {}
    if "env_id" in md:
        return {"method": header.get("method"), "env_id": md.get("env_id"), "training": md.get("training")}
    return {
        "method": header.get("method"),
        "system": md.get("system"),
        "seed": md.get("seed"),
        "config": header.get("config"),
    }


def claim_checkpoint(directory: str | Path, wanted: Mapping[str, Any], overwrite: bool = False) -> bool:
    """Whether ``directory`` already holds the checkpoint of identity ``wanted``
    (:func:`checkpoint_identity`): True, reuse it. False: train into it (nothing there, or
    ``overwrite``, which deletes the checkpoint there first). A checkpoint of another identity, or
    a folder holding another command's ``config.json``, raises ``ValueError`` naming what differs."""
    from tldr_gym.outputs import HINT, check_same, clear, present

    directory = Path(directory)
    if overwrite:
        clear(directory, (CONFIG_FILE, TENSORS_FILE))
        return False
    if not present(directory, (CONFIG_FILE, TENSORS_FILE)):
        return False
    try:
        header = read_header(directory)
    except ValueError as exc:
        raise ValueError(f"--out {directory} holds something that is not a valid checkpoint ({exc}); {HINT}") from None
    check_same(directory, "a checkpoint", checkpoint_identity(header), wanted)
    return True


# -- header validation ------------------------------------------------------------------------
def header_count(
    header: Mapping[str, Any], key: str, where: Any, minimum: int = 1, allow_none: bool = False
) -> int | None:
    """``header[key]`` as a JSON integer >= ``minimum`` (``"3"``, ``3.0`` and ``true`` refused)."""
    value: Any = header.get(key)
    if value is None and allow_none and key in header:
        return None
    if not is_int(value) or value < minimum:
        extra = " or null" if allow_none else ""
        raise ValueError(
            f"checkpoint {where}: field {key!r} = {value!r} is invalid; valid range is integers >= {minimum}{extra}"
        )
    return int(value)


def header_positive(header: Mapping[str, Any], key: str, where: Any) -> float:
    """``header[key]`` as a finite number > 0."""
    value: Any = header.get(key)
    if not (is_number(value) and math.isfinite(value) and value > 0):
        raise ValueError(f"checkpoint {where}: field {key!r} = {value!r} is invalid; valid range is finite numbers > 0")
    return float(value)


def header_numbers(header: Mapping[str, Any], key: str, where: Any, minimum: float | None = None) -> list[float]:
    """``header[key]`` as a list of finite numbers (each >= ``minimum`` when given)."""
    value: Any = header.get(key)
    ok = isinstance(value, list) and all(is_number(v) and math.isfinite(v) for v in value)
    if ok and minimum is not None:
        ok = all(v >= minimum for v in value)
    if not ok:
        bound = "" if minimum is None else f" >= {minimum:g}"
        raise ValueError(
            f"checkpoint {where}: field {key!r} = {value!r} is invalid; expected a list of finite numbers{bound}"
        )
    return [float(v) for v in value]


def _check_history(history: Any, where: Any) -> list[dict[str, float]]:
    ok = isinstance(history, list) and all(
        isinstance(h, dict) and all(isinstance(k, str) and is_number(v) and math.isfinite(v) for k, v in h.items())
        for h in history
    )
    if not ok:
        raise ValueError(
            f"checkpoint {where}: field 'history' is invalid; expected a list of objects of finite numbers"
        )
    return [dict(h) for h in history]


def validate_header(meta: Any, where: Any) -> dict[str, Any]:
    """The fields every header shares, checked (raises ``ValueError`` naming the field and ``where``).

    The method must be registered, its config parse, and the header's rank agree with the
    config's rank field (null for a method without one); the learner class's ``_check_header``
    checks its own fields.
    """
    from tldr_gym.meta.common import config_from_dict
    from tldr_gym.meta.registry import get_learner

    if not isinstance(meta, dict):
        raise ValueError(f"checkpoint {where}: the header must be a JSON object, got {type(meta).__name__}")
    fmt = meta.get("format")
    if fmt in OLD_FORMATS:
        raise ValueError(
            f"checkpoint {where} has the old format {fmt!r}, without a tensor checksum: retrain it "
            f"(this version reads {CHECKPOINT_FORMAT!r})"
        )
    if fmt != CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint {where}: unknown checkpoint format {fmt!r}; expected {CHECKPOINT_FORMAT!r}")
    missing = [k for k in HEADER_FIELDS if k not in meta]
    if missing:
        hint = " (written before checksums: retrain it)" if missing == ["tensors_sha256"] else ""
        raise ValueError(f"checkpoint {where}: the header lacks field(s) {missing}{hint}")
    method = meta["method"]
    if not isinstance(method, str):
        raise ValueError(f"checkpoint {where}: field 'method' = {method!r} is invalid; expected a method name")
    try:
        spec = get_learner(method)
    except ValueError as exc:
        raise ValueError(f"checkpoint {where} holds an unknown method: {exc}") from None
    header_count(meta, "input_dim", where)
    header_count(meta, "n_outputs", where)
    rank = header_count(meta, "rank", where, allow_none=spec.rank_field is None)
    if spec.rank_field is None and rank is not None:
        raise ValueError(
            f"checkpoint {where}: field 'rank' = {rank!r} is invalid; method {method!r} has no rank (null)"
        )
    header_positive(meta, "output_scale", where)
    _check_history(meta["history"], where)
    if not isinstance(meta["metadata"], dict):
        raise ValueError(f"checkpoint {where}: field 'metadata' = {meta['metadata']!r} is invalid; expected an object")
    try:
        config = config_from_dict(
            spec.config_cls, {**meta["config"]} if isinstance(meta["config"], dict) else meta["config"]
        )
    except (ValueError, TypeError) as exc:
        raise ValueError(f"checkpoint {where}: field 'config' is invalid: {exc}") from None
    if spec.rank_field is not None:
        configured = getattr(config, spec.rank_field)
        if is_int(configured) and configured != rank:
            raise ValueError(
                f"checkpoint {where}: field 'rank' = {rank} disagrees with config {spec.rank_field} = {configured}"
            )
    table = meta["tensors"]
    if not (
        isinstance(table, dict)
        and all(isinstance(s, list) and all(is_int(n) and n >= 0 for n in s) for s in table.values())
    ):
        raise ValueError(
            f"checkpoint {where}: field 'tensors' is invalid; expected an object of shapes (lists of integers)"
        )
    sha = meta["tensors_sha256"]
    if not (isinstance(sha, str) and len(sha) == 64 and all(c in "0123456789abcdef" for c in sha)):
        raise ValueError(f"checkpoint {where}: field 'tensors_sha256' = {sha!r} is invalid; expected 64 hex digits")
    spec.learner_cls._check_header(meta, where)
    return meta


def read_header(directory: str | Path) -> dict[str, Any]:
    """The validated JSON header of a checkpoint, without reading its tensors."""
    directory, cfg_path, ten_path = checkpoint_files(directory)
    for p in (cfg_path, ten_path):
        if not p.is_file():
            raise ValueError(f"not a tldr-gym checkpoint: {p} is missing")
    try:
        meta = json.loads(cfg_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"malformed checkpoint config {cfg_path}: {exc}") from None
    return validate_header(meta, cfg_path)


def read_tensors(directory: str | Path, header: Mapping[str, Any]) -> dict[str, torch.Tensor]:
    """The tensors of a checkpoint, checked against the header's checksum and shape table."""
    from safetensors import SafetensorError
    from safetensors.torch import load as load_bytes

    directory, _, ten_path = checkpoint_files(directory)
    data = ten_path.read_bytes()
    if hashlib.sha256(data).hexdigest() != header["tensors_sha256"]:
        raise ValueError(
            f"{ten_path} does not match the tensors_sha256 of its {CONFIG_FILE}: the tensor file is "
            "corrupted, truncated or was modified"
        )
    try:
        tensors = load_bytes(data)
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise ValueError(f"malformed or truncated tensor file {ten_path}: {exc}") from None
    expected = header["tensors"]
    if set(expected) != set(tensors):
        raise ValueError(
            f"checkpoint mismatch in {directory}: config lists tensors {sorted(expected)}, file holds {sorted(tensors)}"
        )
    for k, shape in expected.items():
        if list(tensors[k].shape) != list(shape):
            raise ValueError(
                f"checkpoint mismatch in {directory}: tensor {k!r} has shape {list(tensors[k].shape)}, "
                f"config says {shape}"
            )
        if not torch.all(torch.isfinite(tensors[k])):
            raise ValueError(f"checkpoint {directory}: tensor {k!r} holds NaN or inf")
    return tensors


def expect_shapes(tensors: Mapping[str, torch.Tensor], expected: Mapping[str, tuple[int, ...]], where: Any) -> None:
    """Check the tensors a learner needs against the shapes its config implies."""
    missing = sorted(set(expected) - set(tensors))
    if missing:
        raise ValueError(f"checkpoint {where} lacks tensor(s) {missing}")
    for k, shape in expected.items():
        if tuple(tensors[k].shape) != tuple(shape):
            raise ValueError(
                f"checkpoint {where}: tensor {k!r} has shape {tuple(tensors[k].shape)}, the config "
                f"implies {tuple(shape)}"
            )
