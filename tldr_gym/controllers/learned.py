"""Meta-learned models in the control loop: one call from a learner to an adaptive controller.

>>> ctrl = adaptive_controller(env, tldr_gym.meta.load("checkpoints/TwoLinkArm-v0/tldr"))
>>> obs, info = env.reset(seed=0); ctrl.reset()
>>> obs, _, _, _, info = env.step(ctrl(obs)); ctrl.observe(info)
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from tldr_gym.controllers.adaptation import GradientModel, LinearRLSModel, OnlineModel
from tldr_gym.controllers.baselines import make_controller
from tldr_gym.controllers.estimation import realistic_learning, realistic_noise_var
from tldr_gym.controllers.tracking import TrackingController
from tldr_gym.defaults import DEFAULTS, default_shots

if TYPE_CHECKING:  # a learner's module imports torch; the controllers themselves do not
    from tldr_gym.meta.base import MetaLearner, TaskLinearLearner


def tldr_model(
    learner: TaskLinearLearner,
    shots: int,
    forgetting: float = DEFAULTS.forgetting,
    noise_var: float | None = None,
    **learning: Any,
) -> LinearRLSModel:
    """TLDR's online model: its NumPy features ``learner.features``, the prior (mean training
    weights, their covariance and the learner's noise variance, or ``noise_var`` if larger: the
    sensors' noise), least squares after ``shots`` transitions, then RLS with forgetting. Per
    transition the model evaluates the features and the bias together (``learner.columns``: one
    forward pass of TLDR's network). ``learning``: how it learns from measurements, the keyword
    arguments ``row_filter``, ``estimate_noise``, ``actuated`` and ``gain_std`` of
    :class:`~tldr_gym.controllers.adaptation.LinearRLSModel` (realistic sensing's:
    :func:`~tldr_gym.controllers.estimation.realistic_learning`)."""
    prior = learner.prior()
    return LinearRLSModel(
        learner.features,
        prior.weights,
        prior.covariance,
        shots,
        forgetting=forgetting,
        noise_var=max(float(learner.noise_var), 1e-8, noise_var or 0.0),
        bias=learner.bias_feature,
        columns=learner.columns,
        **learning,
    )


def gradient_model(
    learner: MetaLearner, shots: int, readapt_every: int | None = DEFAULTS.readapt_every, window: int | None = None
) -> GradientModel:
    """MAML / ANIL / CoDA online: the prior, ``learner.adapt`` after ``shots`` transitions, and
    again every ``readapt_every`` transitions on the latest ``window`` (default
    max(shots, DEFAULTS.window))."""
    return GradientModel(
        learner.prior(), learner.adapt, shots, readapt_every=readapt_every, window=window or max(shots, DEFAULTS.window)
    )


def online_model(
    learner: MetaLearner,
    shots: int,
    forgetting: float = DEFAULTS.forgetting,
    noise_var: float | None = None,
    **learning: Any,
) -> OnlineModel:
    """A task-linear learner (:class:`~tldr_gym.meta.base.TaskLinearLearner`: TLDR) gets least
    squares + RLS on its features (``noise_var``: a floor on its noise variance; ``learning``: how
    it learns from measurements, :func:`tldr_model`); any other its own gradient steps."""
    from tldr_gym.meta.base import TaskLinearLearner

    if isinstance(learner, TaskLinearLearner):
        return tldr_model(learner, shots, forgetting, noise_var, **learning)
    return gradient_model(learner, shots)


def adaptive_controller(
    env: Any,
    learner: MetaLearner,
    shots: int | None = None,
    bandwidth: float | None = None,
    forgetting: float = DEFAULTS.forgetting,
    noise_var: float | None = None,
) -> TrackingController:
    """Computed torque (or PFL on the acrobot) driven by ``learner`` adapted online from ``shots``
    transitions (default K = r, r the env's true rank, as in ``tldr-gym evaluate`` and the
    benchmark; a learner may have more features than r). ``noise_var``: a floor on a task-linear
    learner's torque-noise variance (default: none in ideal sensing,
    ``DEFAULTS.realistic_noise_var`` for an env in realistic sensing, as the harness). For an env in
    realistic sensing the controller estimates its transitions from ``measured_info(info)``
    (:func:`~tldr_gym.controllers.baselines.make_controller`)."""
    k = shots if shots is not None else default_shots(env.unwrapped.system.rank)
    noise_var = realistic_noise_var(env, noise_var)
    return make_controller(env, online_model(learner, k, forgetting, noise_var, **realistic_learning(env)), bandwidth)
