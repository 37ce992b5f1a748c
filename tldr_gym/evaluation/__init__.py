"""The benchmark harness: methods as policies, one rollout loop, resumable parallel evaluation,
training for envs, reports, RL training and the default suite.

Submodules: :mod:`~tldr_gym.evaluation.methods` (the methods' registry),
:mod:`~tldr_gym.evaluation.policy` (the policy protocol), :mod:`~tldr_gym.evaluation.loop`
(the episode loop), :mod:`~tldr_gym.evaluation.episode` (one seeded episode as a job; the
payload scenario), :mod:`~tldr_gym.evaluation.harness` (``tldr-gym evaluate``),
:mod:`~tldr_gym.evaluation.data` and :mod:`~tldr_gym.evaluation.training` (meta-training data and
models for an env), :mod:`~tldr_gym.evaluation.report` (tables and plots),
:mod:`~tldr_gym.evaluation.rl` (``tldr-gym train-rl``) and :mod:`~tldr_gym.evaluation.suite`
(``tldr-gym benchmark``). Importing this package is cheap; the names below load their submodule
on first use. No name here is also a submodule's (``tldr_gym.evaluation.rollout`` is the function,
whatever was imported before; ``tests/test_package_names.py`` checks every package).
"""

_LAZY = {
    "EpisodeJob": "episode",
    "run_job": "episode",
    "SCENARIOS": "episode",
    "EvaluateConfig": "harness",
    "evaluate": "harness",
    "BACKENDS": "harness",
    "MethodSpec": "methods",
    "MethodContext": "methods",
    "register_method": "methods",
    "method_names": "methods",
    "get_method": "methods",
    "make_policy": "methods",
    "Policy": "policy",
    "BasePolicy": "policy",
    "ControllerPolicy": "policy",
    "Episode": "loop",
    "Event": "loop",
    "rollout": "loop",
    "training_spec": "training",
    "train_for_env": "training",
    "RLConfig": "rl",
    "train_rl": "rl",
    "SuiteConfig": "suite",
    "run_suite": "suite",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"tldr_gym.evaluation.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'tldr_gym.evaluation' has no attribute {name!r}")


__all__ = list(_LAZY)
