"""Meta-learners on one interface: TLDR, MAML, ANIL and CoDA.

:func:`make_learner` builds any of :data:`METHODS` from the problem's dimensions and a config;
:func:`load` reads any checkpoint back (safetensors + JSON, never pickle).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from tldr_gym.meta.base import MetaLearner, Predictor, TaskData

METHODS = ("tldr", "maml", "anil", "coda")


def check_method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; valid methods are {', '.join(METHODS)}")
    return method


def config_class(method: str) -> type:
    check_method(method)
    if method == "tldr":
        from tldr_gym.meta.tldr import TLDRConfig

        return TLDRConfig
    if method == "coda":
        from tldr_gym.meta.coda import CoDAConfig

        return CoDAConfig
    from tldr_gym.meta.maml import MAMLConfig

    return MAMLConfig


def make_learner(method: str, input_dim: int, n_outputs: int, rank: int | str, **config: Any) -> MetaLearner:
    """A fresh learner for ``y = V(x) w`` with ``x`` in R^input_dim and ``y`` in R^n_outputs.

    ``rank`` is TLDR's r (or ``"auto"``) and CoDA's context dimension; MAML and ANIL ignore it.
    ``config`` holds fields of the method's config dataclass (unknown names raise ``ValueError``).
    """
    from tldr_gym.meta.common import config_from_dict

    check_method(method)
    cls = config_class(method)
    if method == "tldr":
        from tldr_gym.meta.tldr import TLDR

        return TLDR(input_dim, n_outputs, config_from_dict(cls, {"rank": rank, **config}))
    if method == "coda":
        from tldr_gym.meta.coda import CoDA

        if rank == "auto":
            raise ValueError("CoDA needs an integer context dimension; rank='auto' is TLDR only")
        return CoDA(input_dim, n_outputs, config_from_dict(cls, {"context_dim": rank, **config}))
    from tldr_gym.meta.maml import ANIL, MAML

    if method == "anil":
        return ANIL(input_dim, n_outputs, config_from_dict(cls, {"head_only": True, **config}))
    return MAML(input_dim, n_outputs, config_from_dict(cls, config))


def load(path: str | Path) -> MetaLearner:
    """Load a checkpoint directory written by any learner's ``save``."""
    from tldr_gym.meta.common import read_checkpoint

    meta, tensors = read_checkpoint(path)
    method = meta.get("method")
    if method not in METHODS:
        raise ValueError(f"checkpoint {path} holds unknown method {method!r}; valid methods are {', '.join(METHODS)}")
    if method == "tldr":
        from tldr_gym.meta.tldr import TLDR as cls
    elif method == "coda":
        from tldr_gym.meta.coda import CoDA as cls
    elif method == "anil":
        from tldr_gym.meta.maml import ANIL as cls
    else:
        from tldr_gym.meta.maml import MAML as cls
    return cls._from_checkpoint(meta, tensors, str(path))


__all__ = ["METHODS", "MetaLearner", "Predictor", "TaskData", "check_method", "config_class", "load", "make_learner"]
