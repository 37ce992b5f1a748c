"""Checkpoints as plain data: tensors in safetensors, everything else in a validated JSON header.

A checkpoint is a directory holding ``model.safetensors`` and ``config.json``. The header names
the method, the problem's dimensions, the rank, the config, the output scale, the training
history, the caller's metadata, the tensors' shapes and the SHA-256 of the tensor file. The
tensor file is written byte for byte by :func:`safetensors_bytes` (sorted names and metadata), so
saving the same model twice gives identical files.

``header_sha256`` seals the whole header, the tensor file's checksum included, so it covers
everything that defines the model; ``field_sha256`` (a short digest per field, and per field of
``config`` and ``metadata``) lets :func:`read_header` name the field an edit changed. A checkpoint
is written as a whole (:func:`tldr_gym.outputs.replace_folder`): a failed save leaves the previous
one loadable.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from tldr_gym.meta.registry import check_method, get_learner
from tldr_gym.meta.validation import is_int, is_number

if TYPE_CHECKING:
    from tldr_gym.meta.base import MetaLearner

CHECKPOINT_FORMAT = "tldr-gym-meta/3"
#: formats this version recognises but refuses (they carry no checksum)
OLD_FORMATS = ("tldr-gym-meta/1",)
#: the format whose checksum covers the tensors only: refused, :func:`rehash` re-seals it
TENSORS_ONLY_FORMAT = "tldr-gym-meta/2"
#: how to re-seal a checkpoint of :data:`TENSORS_ONLY_FORMAT`
REHASH_HINT = "python -m tldr_gym.meta.rehash DIR"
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
    "field_sha256",
    "header_sha256",
)
#: the fields of the header whose own fields get a digest each (to name the one edited)
_NESTED = ("config", "metadata")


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


def _canonical(value: Any) -> bytes:
    return json.dumps(value, sort_keys=True, separators=(",", ":")).encode()


def field_digests(header: Mapping[str, Any]) -> dict[str, str]:
    """A short SHA-256 digest of each field of ``header`` (but the two seals), and of each field
    of its ``config`` and ``metadata`` (``config.activation``): what names the field an edit changed."""
    out = {}
    for key, value in header.items():
        if key in ("field_sha256", "header_sha256"):
            continue
        if key in _NESTED and isinstance(value, dict):
            for sub, v in value.items():
                out[f"{key}.{sub}"] = hashlib.sha256(_canonical(v)).hexdigest()[:16]
            out[key] = hashlib.sha256(_canonical(sorted(value))).hexdigest()[:16]  # its set of fields
        else:
            out[key] = hashlib.sha256(_canonical(value)).hexdigest()[:16]
    return out


def header_digest(header: Mapping[str, Any]) -> str:
    """The SHA-256 of the whole header but ``header_sha256`` (the tensor file's checksum
    ``tensors_sha256`` and ``field_sha256`` included)."""
    return hashlib.sha256(_canonical({k: v for k, v in header.items() if k != "header_sha256"})).hexdigest()


def seal(header: Mapping[str, Any]) -> dict[str, Any]:
    """``header`` with its ``field_sha256`` and ``header_sha256`` computed."""
    meta = {k: v for k, v in header.items() if k not in ("field_sha256", "header_sha256")}
    meta = json.loads(json.dumps(meta))  # as it reads back (tuples as lists)
    meta["field_sha256"] = field_digests(meta)
    meta["header_sha256"] = header_digest(meta)
    return meta


def check_seal(meta: Mapping[str, Any], where: Any) -> None:
    """Refuse a header whose ``header_sha256`` does not match it, naming the fields that differ
    from the digests it was saved with where they tell (``ValueError``)."""
    sha = meta.get("header_sha256")
    if not isinstance(sha, str):
        raise ValueError(f"checkpoint {where}: the header lacks its checksum 'header_sha256'")
    if header_digest(meta) == sha:
        return
    saved = meta.get("field_sha256")
    changed: list[str] = []
    if isinstance(saved, dict):
        now = field_digests(meta)
        changed = sorted(k for k in set(now) | set(saved) if now.get(k) != saved.get(k))
        nested = {k.split(".", 1)[0] for k in changed if "." in k}
        changed = [k for k in changed if k not in nested]  # config.hidden, not config as well
    named = f": field(s) {changed} differ from what was saved" if changed else ""
    raise ValueError(
        f"checkpoint {where} does not match its checksum 'header_sha256'{named}; the config was edited or "
        "corrupted after it was saved (retrain it, or save it again from the model that made it)"
    )


def write_checkpoint(directory: str | Path, header: Mapping[str, Any], tensors: Mapping[str, torch.Tensor]) -> Path:
    """Write ``tensors`` and ``header`` (which must name its ``method``); returns the directory.

    The checkpoint is written into a new folder beside ``directory`` and swapped in as a whole
    (:func:`tldr_gym.outputs.replace_folder`): a failed write leaves the previous checkpoint there."""
    from tldr_gym.outputs import replace_folder

    data = safetensors_bytes(tensors, {"format": CHECKPOINT_FORMAT, "method": str(header["method"])})
    meta = seal(
        {
            **header,
            "format": CHECKPOINT_FORMAT,
            "tensors": {k: list(tensors[k].shape) for k in sorted(tensors)},
            "tensors_sha256": hashlib.sha256(data).hexdigest(),
        }
    )
    text = json.dumps(meta, indent=2, sort_keys=True) + "\n"

    def fill(folder: Path) -> None:
        (folder / TENSORS_FILE).write_bytes(data)
        (folder / CONFIG_FILE).write_text(text)

    replace_folder(directory, fill)
    return Path(directory)


def rehash(directory: str | Path) -> Path:
    """Re-seal a checkpoint of the format :data:`TENSORS_ONLY_FORMAT` (or of this one) in place,
    without touching its tensors: its ``tensors_sha256`` is checked against the tensor file, then
    the header, as ``config.json`` holds it now, is sealed (:func:`seal`) under this format and
    validated. Run it only on a ``config.json`` you trust: whatever it holds is sealed."""
    from tldr_gym.outputs import write_text

    directory, cfg_path, ten_path = checkpoint_files(directory)
    try:
        meta = json.loads(cfg_path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"malformed checkpoint config {cfg_path}: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") not in (TENSORS_ONLY_FORMAT, CHECKPOINT_FORMAT):
        fmt = meta.get("format") if isinstance(meta, dict) else None
        raise ValueError(f"{cfg_path}: format {fmt!r} cannot be re-sealed (only {TENSORS_ONLY_FORMAT!r})")
    if not ten_path.is_file() or hashlib.sha256(ten_path.read_bytes()).hexdigest() != meta.get("tensors_sha256"):
        raise ValueError(f"{ten_path} does not match the tensors_sha256 of its {CONFIG_FILE}: not re-sealed")
    meta = seal({**meta, "format": CHECKPOINT_FORMAT})
    validate_header(meta, cfg_path)
    write_text(cfg_path, json.dumps(meta, indent=2, sort_keys=True) + "\n")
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
    from tldr_gym.outputs import HINT, check_same, clean_temporaries, clear, present

    directory = Path(directory)
    clean_temporaries(directory)
    clean_temporaries(Path(os.path.abspath(directory)).parent)  # a swap cut short puts the old one back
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
    from tldr_gym.meta.validation import config_from_dict

    if not isinstance(meta, dict):
        raise ValueError(f"checkpoint {where}: the header must be a JSON object, got {type(meta).__name__}")
    fmt = meta.get("format")
    if fmt in OLD_FORMATS:
        raise ValueError(
            f"checkpoint {where} has the old format {fmt!r}, without a tensor checksum: retrain it "
            f"(this version reads {CHECKPOINT_FORMAT!r})"
        )
    if fmt == TENSORS_ONLY_FORMAT:
        raise ValueError(
            f"checkpoint {where} has the format {fmt!r}, whose checksum covers its tensors and not its "
            f"config.json: re-seal it with `{REHASH_HINT}` (if you trust its config.json) or retrain it "
            f"(this version reads {CHECKPOINT_FORMAT!r})"
        )
    if fmt != CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint {where}: unknown checkpoint format {fmt!r}; expected {CHECKPOINT_FORMAT!r}")
    check_seal(meta, where)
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


def safetensors_shapes(path: str | Path) -> dict[str, tuple[int, ...]]:
    """The shapes a safetensors file's own header lists, read without the tensors (its first
    bytes only); ``ValueError`` saying what is wrong with a malformed or truncated file."""
    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            n = int.from_bytes(f.read(8), "little")
            if not 0 < n <= size - 8:
                raise ValueError(f"its header length {n} does not fit a file of {size} bytes")
            table = json.loads(f.read(n))
        return {k: tuple(int(d) for d in v["shape"]) for k, v in table.items() if k != "__metadata__"}
    except (OSError, ValueError, TypeError, KeyError, AttributeError) as exc:
        raise ValueError(str(exc)) from None


def tensor_file_shapes(directory: str | Path, header: Mapping[str, Any]) -> dict[str, tuple[int, ...]]:
    """The tensors' shapes as the tensor file's own header lists them, read without the tensors
    (its first bytes only), checked against the header's shape table ``tensors``: what a learner's
    config implies is compared with it before anything of that size is allocated."""
    directory, _, ten_path = checkpoint_files(directory)
    try:
        shapes = safetensors_shapes(ten_path)
    except ValueError as exc:
        raise ValueError(f"malformed or truncated tensor file {ten_path}: {exc}") from None
    declared = {k: tuple(v) for k, v in header["tensors"].items()}
    if declared != shapes:
        diff = sorted(k for k in set(declared) | set(shapes) if declared.get(k) != shapes.get(k))
        k = diff[0]
        raise ValueError(
            f"checkpoint mismatch in {directory}: field 'tensors' declares {k!r} of shape {declared.get(k)}, "
            f"the tensor file holds {shapes.get(k)}"
        )
    return shapes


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


def checkpoint_info(path: str | Path) -> dict[str, Any]:
    """The validated header of a checkpoint (method, dimensions, rank, config, output scale,
    history, metadata, tensor shapes and checksum), without reading its tensors."""
    return read_header(path)


def load(
    path: str | Path, method: str | None = None, env_id: str | None = None, system: str | None = None
) -> MetaLearner:
    """Load a checkpoint directory written by any registered learner's ``save``.

    ``method``, ``env_id`` and ``system``, when given, must match what the checkpoint holds
    (its method, and the ``env_id`` or ``system`` its metadata records); a mismatch, or a
    checkpoint that records no env or system when one is asked for, raises ``ValueError``
    before any tensor is read.
    """
    where = checkpoint_files(path)[0]
    header = checkpoint_info(path)
    if method is not None and header["method"] != method:
        check_method(method)
        raise ValueError(f"checkpoint {where} holds method {header['method']!r}, asked for {method!r}")
    for key, asked in (("env_id", env_id), ("system", system)):
        if asked is None:
            continue
        held = header["metadata"].get(key)
        if held is None:
            raise ValueError(
                f"checkpoint {where} records no {key} in its metadata, asked for {asked!r}: "
                "retrain it with the metadata, or load it without the check"
            )
        if held != asked:
            raise ValueError(f"checkpoint {where} was trained for {key} {held!r}, asked for {asked!r}")
    return get_learner(header["method"]).learner_cls.load(path)
