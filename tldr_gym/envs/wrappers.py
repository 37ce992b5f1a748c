from __future__ import annotations

import gymnasium as gym
import numpy as np

from tldr_gym.envs.tracking_env import TrackingEnv


class ObserveParams(gym.ObservationWrapper):
    """Append the episode's physical parameters to the observation, for context-aware baselines.

    The parameters come in the field order of the env's parameter dataclass
    (``env.unwrapped.system.params_cls.names()``). Their bounds in the observation space are
    the values the env accepts, not the ``ood`` ranges: a parameter given in ``params`` or
    ``reset(options={"params": ...})`` may lie anywhere in them (``mass1 = 10`` is valid), so
    ``[0, inf)`` for the strictly positive and the non-negative parameters, ``(-inf, inf)`` for
    any other. The sampled ranges are in ``env.unwrapped.system.distribution.ranges``.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, TrackingEnv):
            raise TypeError(f"ObserveParams needs a tldr-gym TrackingEnv, got {type(base).__name__}")
        params_cls = base.system.params_cls
        bounded_below = set(params_cls._positive) | set(params_cls._nonnegative)
        obs_space = env.observation_space
        assert isinstance(obs_space, gym.spaces.Box)
        names = params_cls.names()
        low = np.concatenate([obs_space.low, [0.0 if n in bounded_below else -np.inf for n in names]])
        high = np.concatenate([obs_space.high, np.full(len(names), np.inf)])
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float64)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        params = self.env.unwrapped.params  # type: ignore[attr-defined]
        return np.concatenate([observation, params.as_vector()])
