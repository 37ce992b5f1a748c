"""Swing-up episodes per method: success, time to upright and effort, with a 95% interval.

:func:`swingup_method_model` builds each method's online model for a swing-up env (the classical
methods as in tracking; the learned ones from the checkpoints of the tracking env of the same
chain, by default the shipped ones); :func:`run_swingup_episode` runs one seeded episode with a
:class:`~tldr_gym.controllers.swingup.SwingupController`; :func:`evaluate_swingup` runs many.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tldr_gym.controllers.adaptation import OnlineModel
from tldr_gym.controllers.baselines import CLASSICAL_METHODS, classical_model
from tldr_gym.controllers.estimation import env_sensing, realistic_learning, realistic_noise_var
from tldr_gym.controllers.swingup import ModelFailed, SwingupController, swingup_controller
from tldr_gym.defaults import DEFAULTS, default_shots
from tldr_gym.envs.sensing import measured_info
from tldr_gym.envs.swingup import swingup_spec

SWINGUP_METHODS = ("oracle", "nominal", "regressor", "tldr-rb", "tldr", "maml", "coda")
"""the methods of the swing-up benchmark (issue 22); ``pd`` cannot swing up"""


def swingup_method_model(
    method: str, env: Any, checkpoint: str | Path | None = None, shots: int | None = None
) -> OnlineModel:
    """The online model of ``method`` for the swing-up env ``env``: a classical method's
    (:func:`~tldr_gym.controllers.baselines.classical_model`), or a learned one adapted online from
    ``shots`` transitions (default K = r) on ``checkpoint`` (default: the shipped checkpoint of the
    tracking env of the same chain: the same system)."""
    base = env.unwrapped
    spec = swingup_spec(base.spec.id) if base.spec is not None else None
    if method in CLASSICAL_METHODS:
        if method == "pd":
            raise ValueError("method 'pd' has no model to swing up with; valid are " + ", ".join(SWINGUP_METHODS))
        model = classical_model(method, env, shots)
        assert model is not None
        return model
    from tldr_gym.controllers.learned import online_model

    k = shots if shots is not None else default_shots(base.system.rank)
    if checkpoint is None:
        from tldr_gym import pretrained

        if spec is None:
            raise ValueError("an env made without gym.make has no registered id: pass the checkpoint")
        learner = pretrained.load(spec.tracking_id, method)
    else:
        from tldr_gym.meta import load

        learner = load(Path(checkpoint), method=method, env_id=spec.tracking_id if spec is not None else None)
    noise_var = realistic_noise_var(env, None)
    return online_model(learner, k, DEFAULTS.forgetting, noise_var, **realistic_learning(env))


def run_swingup_episode(env: Any, controller: SwingupController, seed: int) -> dict[str, Any]:
    """One seeded episode: ``success``, ``time_to_upright`` (s, inf if never), ``effort`` (the
    integrated absolute torque, N m s, RealAIGym's), ``fallbacks`` and ``steps``."""
    realistic = env_sensing(env) == "realistic"
    obs, info = env.reset(seed=seed)
    controller.reset(measured_info(info) if realistic else info)
    effort = 0.0
    dt = env.unwrapped.dt
    steps = 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ModelFailed)  # counted in the controller's fallbacks
        while True:
            action = controller(obs)
            obs, _, terminated, truncated, info = env.step(action)
            controller.observe(measured_info(info) if realistic else info)
            effort += float(np.abs(action).sum()) * dt
            steps += 1
            if terminated or truncated:
                break
    return {
        "seed": int(seed),
        "success": bool(info["success"]),
        "time_to_upright": float(info["time_to_upright"]),
        "effort": effort,
        "fallbacks": int(controller.fallbacks),
        "steps": steps,
        "diverged": bool(info.get("diverged", False)),
    }


def wilson_interval(successes: int, n: int) -> tuple[float, float]:
    """The 95% Wilson score interval of a success share (SciPy's; defined at 0 and n, unlike the
    normal approximation)."""
    if n <= 0:
        raise ValueError(f"n = {n!r} is invalid; a success share needs at least one episode")
    from scipy.stats import binomtest

    interval = binomtest(successes, n).proportion_ci(0.95, method="wilson")
    return float(interval.low), float(interval.high)


def summarise(episodes: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """``success_rate``, ``success_ci95``, ``median_time_to_upright`` (of the successful episodes;
    NaN if none), ``median_effort`` and ``fallbacks`` of some episodes."""
    n = len(episodes)
    wins = [e for e in episodes if e["success"]]
    low, high = wilson_interval(len(wins), n)
    return {
        "episodes": n,
        "success_rate": len(wins) / n,
        "success_ci95": [low, high],
        "median_time_to_upright": float(np.median([e["time_to_upright"] for e in wins])) if wins else math.nan,
        "median_effort": float(np.median([e["effort"] for e in episodes])),
        "fallbacks": int(sum(e["fallbacks"] for e in episodes)),
    }


def evaluate_swingup(
    env: Any, method: str, episodes: int, first_seed: int = 0, checkpoint: str | Path | None = None, **kwargs: Any
) -> dict[str, Any]:
    """``episodes`` seeded episodes (seeds ``first_seed + i``) of ``method`` on ``env``: the
    summary (:func:`summarise`) and the episodes. ``kwargs`` go to the controller."""
    controller = swingup_controller(env, swingup_method_model(method, env, checkpoint), **kwargs)
    rows = [run_swingup_episode(env, controller, first_seed + i) for i in range(episodes)]
    return {**summarise(rows), "episodes_detail": rows}
