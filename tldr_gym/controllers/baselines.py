"""Controllers of the classical methods for a tldr-gym env, and the shared helpers.

- ``oracle``: computed torque / PFL with the true model (the env's true weights, followed
  through a mid-episode parameter change);
- ``nominal``: the true features at the training-mean parameters, never adapted;
- ``pd``: PD alone;
- ``regressor``: classical adaptive computed torque: the true regressor ``V*`` with the nominal
  weights as prior, least squares after K shots, then RLS with forgetting.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tldr_gym.controllers.adaptation import FixedModel, LinearRLSModel, OnlineModel, TrueModel
from tldr_gym.controllers.models import LinearModel
from tldr_gym.controllers.tracking import TrackingController

CLASSICAL_METHODS = ("oracle", "nominal", "pd", "regressor")


def unwrapped(env: Any) -> Any:
    return getattr(env, "unwrapped", env)


def weight_prior(system: Any, n_samples: int = 2000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance of the true weights over the training split (seeded draws)."""
    rng = np.random.default_rng(seed)
    ws = np.stack([system.weights(system.distribution.sample(rng, "train")) for _ in range(n_samples)])
    return ws.mean(axis=0), np.cov(ws, rowvar=False)


def default_shots(rank: int) -> int:
    """K = 2r."""
    return 2 * int(rank)


def make_controller(env: Any, model: OnlineModel | None, bandwidth: float = 10.0, **kwargs: Any) -> TrackingController:
    """A :class:`TrackingController` for a tldr-gym env and an online model."""
    base = unwrapped(env)
    kwargs.setdefault("sample_time", getattr(base, "dt", None))
    return TrackingController(
        base.system, model, base.tracked_joints, base.torque_limits, bandwidth=bandwidth, **kwargs
    )


def classical_controller(
    method: str,
    env: Any,
    shots: int | None = None,
    forgetting: float = 0.995,
    bandwidth: float = 10.0,
) -> TrackingController:
    """The controller of one of :data:`CLASSICAL_METHODS` for ``env`` (reset before each episode;
    the oracle reads the true weights from each step's ``info``)."""
    base = unwrapped(env)
    system = base.system
    if method not in CLASSICAL_METHODS:
        raise ValueError(f"unknown classical method {method!r}; valid methods are {', '.join(CLASSICAL_METHODS)}")
    if method == "pd":
        return make_controller(env, None, bandwidth)
    nominal_w = system.weights(system.distribution.mean())
    model: OnlineModel
    if method == "oracle":
        w = base.true_weights if base.true_weights is not None else nominal_w
        model = TrueModel(system.features, w)
    elif method == "nominal":
        model = FixedModel(LinearModel(system.features, nominal_w))
    else:
        _, cov = weight_prior(system)
        model = LinearRLSModel(
            system.features,
            nominal_w,
            cov,
            shots if shots is not None else default_shots(system.rank),
            forgetting=forgetting,
        )
    return make_controller(env, model, bandwidth)


def run_episode(env: Any, controller: TrackingController, seed: int, options: dict | None = None,
                max_steps: int | None = None) -> dict[str, np.ndarray]:
    """Run one episode; returns the per-step tracking errors, applied torques and diverged flag.

    The oracle's true model is set from the env's true weights after the reset.
    """
    obs, info = env.reset(seed=seed, options=options)
    controller.reset()
    if isinstance(controller.model, TrueModel):
        controller.model.set_weights(info["true_weights"])
    errors, torques = [], []
    diverged = False
    n = max_steps if max_steps is not None else 10**9
    for _ in range(n):
        q, qd = unwrapped(env).state
        tau = controller.act(q, qd, info["reference"])
        obs, _, terminated, truncated, info = env.step(tau)
        controller.observe(info)
        errors.append(info["tracking_error"])
        torques.append(info["applied_torque"])
        if info.get("diverged"):
            diverged = True
        if terminated or truncated:
            break
    return {"errors": np.array(errors), "torques": np.array(torques), "diverged": np.array(diverged)}
