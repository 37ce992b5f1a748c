"""Checking and converting the learners' inputs: data and task validation, task padding, and config
dataclasses from plain data (and back)."""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import torch

    from tldr_gym.meta.interface import TaskData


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
        raise ValueError(f"{what}: x and y must hold the same number of points, got x {x.shape} and y {y.shape}")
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
    """Stack tasks of unequal sizes: X (T, N, d), Y (T, N, m) and a 0/1 mask (T, N), float64."""
    n_max = max(t.x.shape[0] for t in tasks)
    d, m = tasks[0].x.shape[1], tasks[0].y.shape[1]
    X = np.zeros((len(tasks), n_max, d))
    Y = np.zeros((len(tasks), n_max, m))
    M = np.zeros((len(tasks), n_max))
    for i, t in enumerate(tasks):
        n = t.x.shape[0]
        X[i, :n], Y[i, :n], M[i, :n] = t.x, t.y, 1.0
        X[i, n:] = t.x[0]  # padding rows are masked out; a real point keeps them finite
    import torch

    return torch.from_numpy(X), torch.from_numpy(Y), torch.from_numpy(M)


def stack_xy(tasks: Sequence[TaskData]) -> tuple[np.ndarray, np.ndarray]:
    return np.concatenate([t.x for t in tasks]), np.concatenate([t.y for t in tasks])


def is_int(value: Any) -> bool:
    """A true integer: ``int`` or a NumPy integer, not a bool, a float or a string."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def check_positive_int(name: str, value: Any, minimum: int = 1) -> int:
    if not is_int(value) or value < minimum:
        raise ValueError(f"{name} = {value!r} is invalid; valid range is integers >= {minimum}")
    return int(value)


def check_positive(name: str, value: Any, allow_zero: bool = False) -> float:
    ok = is_number(value)
    if ok:
        value = float(value)
        ok = np.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        rng = "[0, inf)" if allow_zero else "(0, inf)"
        raise ValueError(f"{name} = {value!r} is invalid; valid range is {rng}")
    return float(value)


# -- configs -----------------------------------------------------------------------------------
@functools.cache
def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _members(tp: Any) -> tuple[Any, ...]:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return typing.get_args(tp)
    return (tp,)


def check_field_types(config: Any) -> None:
    """Refuse a config field whose value has the wrong kind, naming the field and what it takes.

    Checks the fields annotated ``bool``, ``str`` or ``tuple[int, ...]`` (alone or with
    ``None``); numeric fields are left to the config's own range checks, which refuse a wrong
    type with the valid range (``steps = 3.5 is invalid; valid range is integers >= 0``).
    """
    config_cls: type = type(config)  # typed: mypy does not see type[Any] as Hashable (the cache's key)
    for f in dataclasses.fields(config):
        members = _members(_field_types(config_cls).get(f.name))
        value = getattr(config, f.name)
        if value is None and type(None) in members:
            continue
        kinds = [m for m in members if m is not type(None)]
        if kinds == [bool]:
            if not isinstance(value, (bool, np.bool_)):
                raise ValueError(f"{f.name} = {value!r} is invalid; valid values are true and false")
        elif kinds == [str]:
            if not isinstance(value, str):
                raise ValueError(f"{f.name} = {value!r} is invalid; expected a string")
        elif len(kinds) == 1 and typing.get_origin(kinds[0]) is tuple and typing.get_args(kinds[0]) == (int, Ellipsis):
            if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)) or not all(map(is_int, value)):
                raise ValueError(f"{f.name} = {value!r} is invalid; expected a list of integers, e.g. [16, 16]")


def config_from_dict(cls: type, values: Mapping[str, Any]) -> Any:
    """A config dataclass from a mapping; unknown keys and values of the wrong kind raise
    ``ValueError`` naming the field and the valid fields or values."""
    if not isinstance(values, Mapping):
        raise ValueError(f"a {cls.__name__} needs a mapping of field names to values, got {type(values).__name__}")
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(values) - set(names), key=str)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} field(s) {unknown}; valid fields are {names}")
    types_ = _field_types(cls)
    tuples = {k for k, tp in types_.items() if any(typing.get_origin(m) is tuple for m in _members(tp))}
    kwargs = {k: (tuple(v) if k in tuples and isinstance(v, list) else v) for k, v in values.items()}
    return cls(**kwargs)


def config_to_dict(config: Any) -> dict[str, Any]:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(config).items()}
