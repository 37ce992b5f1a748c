"""The policies: every benchmark method as something that acts on an env, one episode or many.

A method name (``oracle``, ``regressor``, ``tldr``, ``ppo-residual``, a user's own) becomes a
policy through the method registry, :mod:`~tldr_gym.policies.methods` (:func:`make_policy` for one
episode, :func:`batched_policy` for a vector env). The rest holds what they build:
:mod:`~tldr_gym.policies.policy` (the :class:`Policy` protocol the rollout loop drives, and the
controller, random and perturbed policies), :mod:`~tldr_gym.policies.batched` and
:mod:`~tldr_gym.policies.batched_learned` (the same for N episodes in lockstep),
:mod:`~tldr_gym.policies.measured` (a policy seeing only what a realistic sensor measures),
:mod:`~tldr_gym.policies.rl` (the RL baselines' observation and policies) and
:mod:`~tldr_gym.policies.rl_checkpoints` (their files). Training them: :mod:`tldr_gym.training`;
running them: :mod:`tldr_gym.evaluation`.

Importing this package is cheap; the names below load their submodule on first use.
"""

from tldr_gym._lazy import lazy_names

_LAZY = {
    "MethodSpec": "methods",
    "MethodContext": "methods",
    "register_method": "methods",
    "unregister_method": "methods",
    "method_names": "methods",
    "get_method": "methods",
    "check_methods": "methods",
    "make_policy": "methods",
    "batched_policy": "methods",
    "Policy": "policy",
    "BasePolicy": "policy",
    "ControllerPolicy": "policy",
    "RandomPolicy": "policy",
    "BatchedPolicy": "batched",
    "MeasuredPolicy": "measured",
    "HistoryRLPolicy": "rl",
    "RLInterface": "rl",
    "load_policy": "rl_checkpoints",
}


__getattr__ = lazy_names(__name__, _LAZY)

__all__ = list(_LAZY)
