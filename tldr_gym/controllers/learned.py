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
from tldr_gym.defaults import DEFAULTS, default_shots


def tldr_model(learner: Any, shots: int, forgetting: float = DEFAULTS.forgetting) -> LinearRLSModel:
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


def gradient_model(learner: Any, shots: int, readapt_every: int | None = DEFAULTS.readapt_every,
                   window: int | None = None) -> GradientModel:
    """MAML / ANIL / CoDA online: the prior, ``learner.adapt`` after ``shots`` transitions, and
    again every ``readapt_every`` transitions on the latest ``window`` (default
    max(shots, DEFAULTS.window))."""
    return GradientModel(learner.prior(), learner.adapt, shots, readapt_every=readapt_every,
                         window=window or max(shots, DEFAULTS.window))


def online_model(learner: Any, shots: int, forgetting: float = DEFAULTS.forgetting) -> OnlineModel:
    """TLDR (a learner with NumPy ``features``) gets least squares + RLS; others gradient steps."""
    if getattr(learner, "name", None) == "tldr" or (hasattr(learner, "features") and hasattr(learner.prior(), "weights")):
        return tldr_model(learner, shots, forgetting)
    return gradient_model(learner, shots)


def adaptive_controller(env: Any, learner: Any, shots: int | None = None, bandwidth: float = DEFAULTS.bandwidth,
                        forgetting: float = DEFAULTS.forgetting) -> TrackingController:
    """Computed torque (or PFL on the acrobot) driven by ``learner`` adapted online from ``shots``
    transitions (default K = r, r the env's true rank, as in ``tldr-gym evaluate`` and the
    benchmark; a learner may have more features than r)."""
    k = shots if shots is not None else default_shots(env.unwrapped.system.rank)
    return make_controller(env, online_model(learner, k, forgetting), bandwidth)
