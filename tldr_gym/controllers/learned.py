"""Meta-learned models in the control loop: one call from a learner to an adaptive controller.

>>> ctrl = adaptive_controller(env, tldr_gym.meta.load("checkpoints/TwoLinkArm-v0/tldr"))
>>> obs, info = env.reset(seed=0); ctrl.reset()
>>> obs, _, _, _, info = env.step(ctrl(obs)); ctrl.observe(info)
"""

from __future__ import annotations

from typing import Any

from tldr_gym.controllers.adaptation import GradientModel, LinearRLSModel, OnlineModel
from tldr_gym.controllers.baselines import make_controller
from tldr_gym.controllers.tracking import TrackingController


def tldr_model(learner: Any, shots: int, forgetting: float = 0.995) -> LinearRLSModel:
    """TLDR's online model: its NumPy features ``learner.features``, the prior (mean training
    weights, their covariance and the learner's noise variance), least squares after ``shots``
    transitions, then RLS with forgetting."""
    prior = learner.prior()
    cov = getattr(prior, "covariance", None)
    noise_var = float(getattr(prior, "noise_var", None) or getattr(learner, "noise_var", None) or 1e-4)
    config = getattr(learner, "config", None)
    bias = learner.bias_feature if getattr(config, "affine", False) else None
    return LinearRLSModel(learner.features, prior.weights, cov, shots, forgetting=forgetting,
                          noise_var=max(noise_var, 1e-8), bias=bias)


def gradient_model(learner: Any, shots: int, readapt_every: int | None = 100, window: int | None = None) -> GradientModel:
    """MAML / ANIL / CoDA online: the prior, ``learner.adapt`` after ``shots`` transitions, and
    again every ``readapt_every`` transitions on the latest ``window`` (default max(shots, 50))."""
    return GradientModel(learner.prior(), learner.adapt, shots, readapt_every=readapt_every,
                         window=window or max(shots, 50))


def online_model(learner: Any, shots: int, forgetting: float = 0.995) -> OnlineModel:
    """TLDR (a learner with NumPy ``features``) gets least squares + RLS; others gradient steps."""
    if getattr(learner, "name", None) == "tldr" or (hasattr(learner, "features") and hasattr(learner.prior(), "weights")):
        return tldr_model(learner, shots, forgetting)
    return gradient_model(learner, shots)


def adaptive_controller(env: Any, learner: Any, shots: int | None = None, bandwidth: float = 5.0,
                        forgetting: float = 0.995) -> TrackingController:
    """Computed torque (or PFL on the acrobot) driven by ``learner`` adapted online from ``shots``
    transitions (default 2r, r the env's true rank, as in ``tldr-gym evaluate``; a learner may
    have more features than r)."""
    system = getattr(env.unwrapped, "system", None)
    rank = system.rank if system is not None else learner.rank
    k = shots if shots is not None else 2 * int(rank)
    return make_controller(env, online_model(learner, k, forgetting), bandwidth)
