"""Controllers of the classical methods for a tldr-gym env, and the shared helpers.

- ``oracle``: computed torque / PFL with the true model (the env's true weights, followed
  through a mid-episode parameter change; in an env with friction, its friction law too);
- ``nominal``: the true features at the training-mean parameters, never adapted;
- ``pd``: PD alone;
- ``regressor``: classical adaptive computed torque: the true regressor ``V*`` with the nominal
  weights as prior, least squares after K shots, then RLS with forgetting;
- ``regressor-friction``: the same with a Coulomb column per joint beside ``V*``'s viscous
  damping (the smooth law ``tanh(q'_j / v_s)`` of :func:`~tldr_gym.controllers.adaptation.with_friction`,
  coefficient prior ``N(0, FRICTION_PRIOR_STD^2)``): what a control engineer adds for a robot
  with friction.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tldr_gym.controllers.adaptation import FixedModel, LinearRLSModel, OnlineModel, TrueModel, with_friction
from tldr_gym.controllers.estimation import env_sensing, estimator_for, realistic_learning, realistic_noise_var
from tldr_gym.controllers.models import LinearPredictor
from tldr_gym.controllers.tracking import TrackingController
from tldr_gym.defaults import DEFAULTS, default_bandwidth, default_shots

CLASSICAL_METHODS = ("oracle", "nominal", "pd", "regressor", "regressor-friction")

FRICTION_PRIOR_STD = 0.5
"""prior std of each joint's Coulomb coefficient in ``regressor-friction`` (N m): the top of the
suggested range :data:`~tldr_gym.envs.scenarios.DEFAULT_FRICTION`"""


def unwrapped(env: Any) -> Any:
    return getattr(env, "unwrapped", env)


def weight_prior(system: Any, n_samples: int = 2000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance of the true weights over the training split (seeded draws)."""
    rng = np.random.default_rng(seed)
    ws = np.stack([system.weights(system.distribution.sample(rng, "train")) for _ in range(n_samples)])
    return ws.mean(axis=0), np.cov(ws, rowvar=False)


def make_controller(
    env: Any, model: OnlineModel | None, bandwidth: float | None = None, **kwargs: Any
) -> TrackingController:
    """A :class:`TrackingController` for a tldr-gym env and an online model. For an env in
    ``sensing="realistic"`` the controller senses realistically: it estimates its transitions
    from ``measured_info(info)`` with the env's :func:`~tldr_gym.controllers.estimation.estimator_for`
    and refuses the ground truth. ``bandwidth`` (rad/s) defaults to the env's sensing mode's
    (:func:`~tldr_gym.defaults.default_bandwidth`: 5 ideal, 30 realistic)."""
    base = unwrapped(env)
    if bandwidth is None:
        bandwidth = default_bandwidth(env_sensing(env))
    kwargs.setdefault("sample_time", getattr(base, "dt", None))
    kwargs.setdefault("sensing", env_sensing(env))
    if kwargs["sensing"] == "realistic":
        kwargs.setdefault("estimator", estimator_for(env, model))
    return TrackingController(
        base.system, model, base.tracked_joints, base.torque_limits, bandwidth=bandwidth, **kwargs
    )


def classical_controller(
    method: str,
    env: Any,
    shots: int | None = None,
    forgetting: float = DEFAULTS.forgetting,
    bandwidth: float | None = None,
    noise_var: float | None = None,
) -> TrackingController:
    """The controller of one of :data:`CLASSICAL_METHODS` for ``env`` (reset it with the env's
    reset ``info`` before each episode: the oracle reads the episode's true weights there and
    follows them through every step's ``info``). ``shots`` defaults to K = r; ``noise_var``: the
    regressor's torque-noise variance (default 1e-4, the simulator's exact transitions;
    ``DEFAULTS.realistic_noise_var`` for an env in realistic sensing, as the harness; the floor of
    the estimated one with ``DEFAULTS.estimate_noise``)."""
    return make_controller(env, classical_model(method, env, shots, forgetting, noise_var), bandwidth)


def classical_model(
    method: str,
    env: Any,
    shots: int | None = None,
    forgetting: float = DEFAULTS.forgetting,
    noise_var: float | None = None,
) -> OnlineModel | None:
    """The online model of one of :data:`CLASSICAL_METHODS` for ``env`` (None for ``pd``), as
    :func:`classical_controller` drives it."""
    base = unwrapped(env)
    noise_var = realistic_noise_var(env, noise_var)
    system = base.system
    if method not in CLASSICAL_METHODS:
        raise ValueError(f"unknown classical method {method!r}; valid methods are {', '.join(CLASSICAL_METHODS)}")
    if method == "pd":
        return None
    nominal_w = system.weights(system.distribution.mean())
    if method == "oracle":
        w = base.true_weights if base.true_weights is not None else nominal_w
        if getattr(base, "friction_range", None) is not None:  # the true model includes the friction law
            coef = getattr(base, "friction_coef", np.zeros(system.n_dof))
            return TrueModel(with_friction(system.features, system.n_dof), np.concatenate([w, coef]), friction=True)
        return TrueModel(system.features, w)
    if method == "nominal":
        return FixedModel(LinearPredictor(system.features, nominal_w))
    _, cov = weight_prior(system)
    features = system.features
    if method == "regressor-friction":  # Coulomb columns, coefficients 0 +- FRICTION_PRIOR_STD
        n = system.n_dof
        features = with_friction(system.features, n)
        nominal_w = np.concatenate([nominal_w, np.zeros(n)])
        cov = np.block([[cov, np.zeros((len(cov), n))], [np.zeros((n, len(cov))), FRICTION_PRIOR_STD**2 * np.eye(n)]])
    return LinearRLSModel(
        features,
        nominal_w,
        cov,
        shots if shots is not None else default_shots(system.rank),
        forgetting=forgetting,
        noise_var=max(1e-4, noise_var or 0.0),
        **realistic_learning(env),
    )
