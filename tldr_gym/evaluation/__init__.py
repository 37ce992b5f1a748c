"""The benchmark harness: methods as policies, seeded episodes, resumable parallel evaluation,
reports, RL training and the default suite.

Submodules: :mod:`~tldr_gym.evaluation.methods` (every method as a policy),
:mod:`~tldr_gym.evaluation.episode` (one seeded episode as a job; the payload scenario),
:mod:`~tldr_gym.evaluation.harness` (``tldr-gym evaluate``), :mod:`~tldr_gym.evaluation.report`
(tables and plots), :mod:`~tldr_gym.evaluation.rl` (``tldr-gym train-rl``) and
:mod:`~tldr_gym.evaluation.suite` (``tldr-gym benchmark``). Importing this package is cheap;
the names below load their submodule on first use.
"""

from tldr_gym.evaluation.names import ADAPTIVE_METHODS, CLASSICAL_METHODS, LEARNED_METHODS, METHODS, RL_METHODS

_LAZY = {
    "EpisodeJob": "episode", "run_job": "episode", "SCENARIOS": "episode",
    "EvaluateConfig": "harness", "evaluate": "harness", "BACKENDS": "harness",
    "make_policy": "methods", "RLConfig": "rl", "train_rl": "rl",
    "SuiteConfig": "suite", "run_suite": "suite",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"tldr_gym.evaluation.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'tldr_gym.evaluation' has no attribute {name!r}")


__all__ = ["ADAPTIVE_METHODS", "CLASSICAL_METHODS", "LEARNED_METHODS", "METHODS", "RL_METHODS", *_LAZY]
