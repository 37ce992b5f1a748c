"""Shared plumbing: input validation, task padding, configs and safetensors checkpoints."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tldr_gym.meta.base import TaskData

CHECKPOINT_FORMAT = "tldr-gym-meta/1"
TENSORS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"


# -- validation --------------------------------------------------------------------------------
def check_xy(x: Any, y: Any, input_dim: int, n_outputs: int, what: str = "data") -> tuple[np.ndarray, np.ndarray]:
    """``x`` as (N, input_dim) and ``y`` as (N, m) float64, finite, with matching N."""
    x = check_x(x, input_dim, what)
    y = np.asarray(y, dtype=np.float64)
    if y.ndim == 1 and n_outputs == 1 and y.shape[0] == x.shape[0]:
        y = y[:, None]
    if y.ndim != 2 or y.shape[1] != n_outputs:
        raise ValueError(f"{what}: targets y must have shape (N, {n_outputs}), got {y.shape}")
    if y.shape[0] != x.shape[0]:
        raise ValueError(
            f"{what}: x and y must hold the same number of points, got x {x.shape} and y {y.shape}"
        )
    if not np.all(np.isfinite(y)):
        raise ValueError(f"{what}: targets y contain NaN or inf")
    return x, y


def check_x(x: Any, input_dim: int, what: str = "inputs") -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != input_dim:
        raise ValueError(f"{what}: inputs x must have shape (N, {input_dim}), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{what}: inputs x contain NaN or inf")
    return x


def as_batch(x: Any, input_dim: int) -> tuple[np.ndarray, bool]:
    """``x`` as a batch (N, d) and whether it came as a single point (d,)."""
    x = np.asarray(x, dtype=np.float64)
    single = x.ndim == 1
    if single:
        x = x[None, :]
    return check_x(x, input_dim), single


def check_tasks(tasks: Sequence[TaskData], input_dim: int, n_outputs: int) -> list[TaskData]:
    tasks = list(tasks)
    if not tasks:
        raise ValueError("need at least one training task, got none")
    out = []
    for t, task in enumerate(tasks):
        x, y = check_xy(task.x, task.y, input_dim, n_outputs, what=f"task {t}")
        if x.shape[0] == 0:
            raise ValueError(f"task {t} has no data points")
        out.append(dataclasses.replace(task, x=x, y=y))
    return out


def pad_tasks(tasks: Sequence[TaskData]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Stack tasks of unequal sizes: X (T, N, d), Y (T, N, m) and a 0/1 mask (T, N)."""
    n_max = max(t.x.shape[0] for t in tasks)
    d, m = tasks[0].x.shape[1], tasks[0].y.shape[1]
    X = np.zeros((len(tasks), n_max, d))
    Y = np.zeros((len(tasks), n_max, m))
    M = np.zeros((len(tasks), n_max))
    for i, t in enumerate(tasks):
        n = t.x.shape[0]
        X[i, :n], Y[i, :n], M[i, :n] = t.x, t.y, 1.0
        X[i, n:] = t.x[0]  # padding rows are masked out; a real point keeps them finite
    return torch.from_numpy(X), torch.from_numpy(Y), torch.from_numpy(M)


def stack_xy(tasks: Sequence[TaskData]) -> tuple[np.ndarray, np.ndarray]:
    return np.concatenate([t.x for t in tasks]), np.concatenate([t.y for t in tasks])


def check_positive_int(name: str, value: Any, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} = {value!r} is invalid; valid range is integers >= {minimum}")
    return int(value)


def check_positive(name: str, value: Any, allow_zero: bool = False) -> float:
    ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)
    if ok:
        value = float(value)
        ok = np.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        rng = "[0, inf)" if allow_zero else "(0, inf)"
        raise ValueError(f"{name} = {value!r} is invalid; valid range is {rng}")
    return float(value)


# -- configs -----------------------------------------------------------------------------------
def config_from_dict(cls: type, values: Mapping[str, Any]) -> Any:
    """A config dataclass from a mapping; unknown keys raise, naming the valid fields."""
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ValueError(f"unknown {cls.__name__} field(s) {unknown}; valid fields are {names}")
    kwargs = dict(values)
    for f in dataclasses.fields(cls):
        if f.name in kwargs and isinstance(kwargs[f.name], list):
            kwargs[f.name] = tuple(kwargs[f.name])
    return cls(**kwargs)


def config_to_dict(config: Any) -> dict[str, Any]:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(config).items()}


# -- checkpoints -------------------------------------------------------------------------------
def write_checkpoint(directory: str | Path, method: str, header: Mapping[str, Any],
                     tensors: Mapping[str, torch.Tensor]) -> Path:
    """``directory/model.safetensors`` (tensors) and ``directory/config.json`` (everything else)."""
    from safetensors.torch import save_file

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().to(torch.float64).contiguous().clone() for k, v in tensors.items()}
    save_file(tensors, str(directory / TENSORS_FILE), metadata={"format": CHECKPOINT_FORMAT, "method": method})
    meta = {
        "format": CHECKPOINT_FORMAT,
        "method": method,
        **header,
        "tensors": {k: list(v.shape) for k, v in tensors.items()},
    }
    (directory / CONFIG_FILE).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return directory


def learner_header(learner: Any, metadata: Mapping[str, Any] | None, **extra: Any) -> dict[str, Any]:
    """The checkpoint header fields every learner shares, plus its own ``extra`` ones."""
    return {
        "config": config_to_dict(learner.config),
        "input_dim": learner.input_dim,
        "n_outputs": learner.n_outputs,
        "output_scale": learner.output_scale,
        "history": learner.history,
        "metadata": dict(metadata or {}),
        **extra,
    }


def learner_from_header(cls: Any, config_cls: Any, meta: Mapping[str, Any], where: str) -> Any:
    """A fresh ``cls`` learner as a checkpoint header describes it (its method checked, its
    config, dimensions and output scale parsed); the caller loads its tensors."""
    if meta.get("method") != cls.name:
        raise ValueError(f"checkpoint {where} holds method {meta.get('method')!r}, not {cls.name!r}")
    try:
        learner = cls(int(meta["input_dim"]), int(meta["n_outputs"]), config_from_dict(config_cls, meta["config"]))
        learner.output_scale = float(meta["output_scale"])
    except (KeyError, TypeError) as exc:
        raise ValueError(f"checkpoint {where}: malformed config ({exc!r})") from None
    return learner


def read_checkpoint(directory: str | Path) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """The JSON header and the tensors of a checkpoint, validated against each other.

    Raises ``ValueError`` for a missing, malformed, truncated or mismatched checkpoint.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    directory = Path(directory)
    if directory.is_file():
        directory = directory.parent
    cfg_path, ten_path = directory / CONFIG_FILE, directory / TENSORS_FILE
    for p in (cfg_path, ten_path):
        if not p.is_file():
            raise ValueError(f"not a tldr-gym checkpoint: {p} is missing")
    try:
        meta = json.loads(cfg_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"malformed checkpoint config {cfg_path}: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise ValueError(f"{cfg_path}: unknown checkpoint format {got!r}; expected {CHECKPOINT_FORMAT!r}")
    try:
        tensors = load_file(str(ten_path))
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise ValueError(f"malformed or truncated tensor file {ten_path}: {exc}") from None
    expected = meta.get("tensors")
    if not isinstance(expected, dict):
        raise ValueError(f"{cfg_path}: the 'tensors' table is missing")
    if set(expected) != set(tensors):
        raise ValueError(
            f"checkpoint mismatch in {directory}: config lists tensors {sorted(expected)}, "
            f"file holds {sorted(tensors)}"
        )
    for k, shape in expected.items():
        if list(tensors[k].shape) != list(shape):
            raise ValueError(
                f"checkpoint mismatch in {directory}: tensor {k!r} has shape {list(tensors[k].shape)}, "
                f"config says {shape}"
            )
        if not torch.all(torch.isfinite(tensors[k])):
            raise ValueError(f"checkpoint {directory}: tensor {k!r} holds NaN or inf")
    return meta, tensors


def expect_shapes(tensors: Mapping[str, torch.Tensor], expected: Mapping[str, tuple[int, ...]], where: str) -> None:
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
