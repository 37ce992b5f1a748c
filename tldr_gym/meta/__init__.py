"""Meta-learners on one interface: TLDR, MAML, ANIL and CoDA, and any learner registered beside them.

:func:`make_learner` builds a registered method from the problem's dimensions and a config;
:func:`load` reads any checkpoint back (safetensors + JSON, never pickle), :func:`checkpoint_info`
its validated header alone; :func:`learner_names` lists the methods, :func:`learners_for` those
with a preset for a system or an env id, and :func:`learner_preset` gives a method's rank and
config there.
"""

from __future__ import annotations

from tldr_gym.meta.base import MetaLearner, Predictor, TaskData, TaskLinearLearner
from tldr_gym.meta.predictors import LinearPredictor
from tldr_gym.meta.registry import (
    LearnerSpec,
    check_method,
    checkpoint_info,
    config_class,
    get_learner,
    learner_names,
    learner_preset,
    learners_for,
    load,
    make_learner,
    register_learner,
    unregister_learner,
)

# the built-in learners register themselves on import, in this order (the registry's order)
# isort: off
from tldr_gym.meta import tldr as _tldr  # noqa: F401
from tldr_gym.meta import maml as _maml  # noqa: F401
from tldr_gym.meta import coda as _coda  # noqa: F401
# isort: on


def __getattr__(name: str):
    if name == "METHODS":  # kept for old callers: the registry is the source, see learner_names()
        return learner_names()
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
