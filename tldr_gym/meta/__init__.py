"""Meta-learners on one interface: TLDR, MAML, ANIL and CoDA, and any learner registered beside them.

:func:`make_learner` builds a registered method from the problem's dimensions and a config;
:func:`load` reads any checkpoint back (safetensors + JSON, never pickle), :func:`checkpoint_info`
its validated header alone; :func:`learner_names` lists the methods, :func:`learners_for` those
with a preset for a system or an env id, and :func:`learner_preset` gives a method's rank and
config there.

The names below are imported on first use (PEP 562), so ``import tldr_gym.meta`` (and
:func:`learner_names`, what the CLI's ``--help`` reads) imports no torch; the built-in learners
register themselves when a spec is first asked for (:mod:`tldr_gym.meta.registry`).
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import TYPE_CHECKING, Any

from tldr_gym.meta.registry import (
    LearnerSpec,
    check_method,
    config_class,
    get_learner,
    learner_names,
    learner_preset,
    learners_for,
    make_learner,
    register_learner,
    unregister_learner,
)

if TYPE_CHECKING:
    from tldr_gym.meta.base import MetaLearner, Predictor, TaskData, TaskLinearLearner
    from tldr_gym.meta.predictors import LinearPredictor

_LAZY = {
    "load": "tldr_gym.meta.checkpoints",
    "checkpoint_info": "tldr_gym.meta.checkpoints",
    "MetaLearner": "tldr_gym.meta.base",
    "Predictor": "tldr_gym.meta.base",
    "TaskData": "tldr_gym.meta.base",
    "TaskLinearLearner": "tldr_gym.meta.base",
    "LinearPredictor": "tldr_gym.meta.predictors",
}


def __getattr__(name: str) -> Any:
    if name == "METHODS":  # kept for old callers: the registry is the source, see learner_names()
        return learner_names()
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    if importlib.util.find_spec(f"{__name__}.{name}") is not None:  # a submodule: tldr_gym.meta.tldr
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "LearnerSpec",
    "LinearPredictor",
    "MetaLearner",
    "Predictor",
    "TaskData",
    "TaskLinearLearner",
    "check_method",
    "checkpoint_info",
    "config_class",
    "get_learner",
    "learner_names",
    "learner_preset",
    "learners_for",
    "load",
    "make_learner",
    "register_learner",
    "unregister_learner",
]
