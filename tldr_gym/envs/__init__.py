"""MuJoCo tracking envs with physical parameters redrawn every episode, and their registration."""

from __future__ import annotations

import gymnasium as gym

from tldr_gym.envs.pendulum import PendulumEnv
from tldr_gym.envs.reference import ReferenceSpec
from tldr_gym.envs.tracking_env import TrackingEnv, state_from_observation, wrap_angle
from tldr_gym.envs.two_link import AcrobotEnv, TwoLinkArmEnv
from tldr_gym.envs.wrappers import ObserveParams

MAX_EPISODE_STEPS = 1000

#: One registration table: id -> entry point. Bump the version when the dynamics change.
ENV_IDS: dict[str, str] = {
    "tldr_gym/Pendulum-v0": "tldr_gym.envs.pendulum:PendulumEnv",
    "tldr_gym/Acrobot-v0": "tldr_gym.envs.two_link:AcrobotEnv",
    "tldr_gym/TwoLinkArm-v0": "tldr_gym.envs.two_link:TwoLinkArmEnv",
}


def register_envs() -> None:
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, max_episode_steps=MAX_EPISODE_STEPS)


def env_class(env_id: str) -> type[TrackingEnv]:
    """The class behind a registered id (an unknown id raises, listing the valid ones)."""
    if env_id not in ENV_IDS:
        raise ValueError(f"unknown env {env_id!r}; valid envs are {', '.join(ENV_IDS)}")
    module, name = ENV_IDS[env_id].split(":")
    return getattr(__import__(module, fromlist=[name]), name)


__all__ = [
    "ENV_IDS",
    "MAX_EPISODE_STEPS",
    "AcrobotEnv",
    "ObserveParams",
    "PendulumEnv",
    "ReferenceSpec",
    "TrackingEnv",
    "TwoLinkArmEnv",
    "env_class",
    "register_envs",
    "state_from_observation",
    "wrap_angle",
]
