"""Every benchmark method as a policy with one interface: reset, act on an observation, observe.

Methods and what they need:

==============  ==========================================================================
``oracle``      computed torque / PFL with the true model
``nominal``     the true features at the training-mean parameters, never adapted
``pd``          PD alone
``regressor``   true regressor ``V*`` + least squares after K shots + RLS with forgetting
``tldr``        a TLDR checkpoint: learned NumPy features ``V(x; theta)``, prior = mean
                training weights, least squares after K shots + RLS with forgetting
``maml``        a MAML checkpoint: meta-initialisation, gradient steps after K shots
``anil``        an ANIL checkpoint: as MAML, head-only steps
``coda``        a CoDA checkpoint: mean context, context gradient steps after K shots
``sac``/``ppo`` a stable-baselines3 policy trained by ``tldr-gym train-rl``
==============  ==========================================================================

Learned and RL methods load ``<checkpoints>/<method>`` (a :func:`tldr_gym.meta.load` directory,
or ``model.zip`` for RL).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tldr_gym.controllers.adaptation import TrueModel
from tldr_gym.controllers.learned import gradient_model, tldr_model
from tldr_gym.controllers.baselines import classical_controller, make_controller
from tldr_gym.controllers.tracking import TrackingController
from tldr_gym.evaluation.names import ADAPTIVE_METHODS, CLASSICAL_METHODS, LEARNED_METHODS, METHODS, RL_METHODS
#: meta-learners' dataset rows per env: the acrobot's PFL needs the passive row too
ENV_ROWS = {"tldr_gym/Acrobot-v0": "both"}


def check_methods(methods: list[str] | tuple[str, ...]) -> list[str]:
    methods = list(methods)
    if not methods:
        raise ValueError(f"no methods given; valid methods are {', '.join(METHODS)}")
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise ValueError(f"unknown method(s) {bad}; valid methods are {', '.join(METHODS)}")
    return list(dict.fromkeys(methods))


def checkpoint_path(method: str, checkpoints: str | Path | None) -> Path:
    """Where a learned or RL method's checkpoint must be; raises if it is missing."""
    if checkpoints is None:
        raise ValueError(f"method {method!r} needs --checkpoints DIR holding {method}/")
    path = Path(checkpoints) / method
    target = path / "model.zip" if method in RL_METHODS else path
    if not target.exists():
        raise ValueError(f"method {method!r}: no checkpoint at {target}")
    return path


@functools.lru_cache(maxsize=16)
def _load_learner(path: str) -> Any:
    from tldr_gym.meta import load

    return load(path)


@functools.lru_cache(maxsize=8)
def _load_rl(method: str, path: str) -> Any:
    import stable_baselines3 as sb3

    cls = {"sac": sb3.SAC, "ppo": sb3.PPO}[method]
    return cls.load(str(Path(path) / "model.zip"), device="cpu")


@dataclass
class ControllerPolicy:
    """A :class:`TrackingController` as a benchmark policy."""

    controller: TrackingController
    shots: int

    def reset(self, info: dict) -> None:
        self.controller.reset()
        if isinstance(self.controller.model, TrueModel):
            self.controller.model.set_weights(info["true_weights"])

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.controller.act_observation(obs)

    def observe(self, info: dict) -> None:
        self.controller.observe(info)

    @property
    def fallbacks(self) -> int:
        return self.controller.fallbacks

    @property
    def adapted(self) -> bool:
        return self.controller.model is not None and self.controller.model.adapted


class RLPolicy:
    """A stable-baselines3 policy; a non-finite action becomes zero torque and is counted."""

    shots = 0
    adapted = False

    def __init__(self, model: Any, limits: np.ndarray):
        self.model = model
        self.limits = np.asarray(limits, dtype=np.float64)
        self.fallbacks = 0

    def reset(self, info: dict) -> None:
        self.fallbacks = 0

    def act(self, obs: np.ndarray) -> np.ndarray:
        action, _ = self.model.predict(np.asarray(obs, dtype=np.float32), deterministic=True)
        a = np.asarray(action, dtype=np.float64).reshape(self.limits.shape)
        if not np.all(np.isfinite(a)):
            self.fallbacks += 1
            return np.zeros_like(self.limits)
        return np.clip(a, -self.limits, self.limits)

    def observe(self, info: dict) -> None:
        pass


def make_policy(
    method: str,
    env: Any,
    shots: int,
    checkpoints: str | Path | None = None,
    bandwidth: float = 5.0,
    forgetting: float = 0.995,
    readapt_every: int | None = 100,
    window: int | None = None,
    checkpoint: str | Path | None = None,
) -> ControllerPolicy | RLPolicy:
    """The policy of ``method`` for ``env`` (a tldr-gym env, wrapped or not).

    Learned and RL methods load ``checkpoint`` (that method's own directory) if given, else
    ``<checkpoints>/<method>``.
    """
    check_methods([method])
    base = env.unwrapped
    if method in CLASSICAL_METHODS:
        ctrl = classical_controller(method, env, shots=shots, forgetting=forgetting, bandwidth=bandwidth)
        return ControllerPolicy(ctrl, shots)
    if checkpoint is not None:
        path = Path(checkpoint)
        if not (path / "model.zip" if method in RL_METHODS else path).exists():
            raise ValueError(f"method {method!r}: no checkpoint at {path}")
    else:
        path = checkpoint_path(method, checkpoints)
    if method in RL_METHODS:
        return RLPolicy(_load_rl(method, str(path)), base.torque_limits)
    learner = _load_learner(str(path))
    if method == "tldr":
        model = tldr_model(learner, shots, forgetting)
    else:
        model = gradient_model(learner, shots, readapt_every, window)
    return ControllerPolicy(make_controller(env, model, bandwidth), shots)


def episode_metrics(errors: np.ndarray, torques: np.ndarray, shots: int, n_steps: int) -> dict[str, float]:
    """RMSE over the episode (steps missing after a divergence count as an error of pi),
    RMSE after the first ``shots`` steps, and the RMS applied torque."""
    e = np.asarray(errors, dtype=np.float64).reshape(len(errors), -1)
    if len(e) < n_steps:
        pad = np.full((n_steps - len(e), e.shape[1] if e.size else 1), math.pi)
        e = np.concatenate([e, pad]) if e.size else pad
    sq = np.sum(e**2, axis=1) / e.shape[1]  # mean over tracked joints
    after = sq[shots:] if shots < len(sq) else sq[-1:]
    t = np.asarray(torques, dtype=np.float64)
    return {
        "rmse": float(np.sqrt(np.mean(sq))),
        "rmse_after_adaptation": float(np.sqrt(np.mean(after))),
        "effort": float(np.sqrt(np.mean(t**2))) if t.size else 0.0,
    }
