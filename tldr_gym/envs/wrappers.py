from __future__ import annotations

import gymnasium as gym
import numpy as np

from tldr_gym.envs.tracking_env import TrackingEnv


class ObserveParams(gym.ObservationWrapper):
    """Append the episode's physical parameters to the observation, for context-aware baselines.

    The parameters come in the field order of the env's parameter dataclass
    (``env.unwrapped.system.params_cls.names()``), bounded by their out-of-distribution ranges.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, TrackingEnv):
            raise TypeError(f"ObserveParams needs a tldr-gym TrackingEnv, got {type(base).__name__}")
        ranges = base.system.distribution.ranges.values()
        obs_space = env.observation_space
        assert isinstance(obs_space, gym.spaces.Box)
        low = np.concatenate([obs_space.low, [r.ood_low for r in ranges]])
        high = np.concatenate([obs_space.high, [r.ood_high for r in ranges]])
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float64)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        params = self.env.unwrapped.params  # type: ignore[attr-defined]
        return np.concatenate([observation, params.as_vector()])
