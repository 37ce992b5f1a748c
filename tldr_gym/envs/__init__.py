"""MuJoCo tracking envs with physical parameters redrawn every episode, and their registry.

:data:`ENVS` maps each id to a :class:`TrackingEnvSpec`: what the harness, the controllers, the
data collection and the CLI need to know about the env (its system, actuated and tracked
joints, torque limits, default reference, true rank), read off the env class once at
registration. :func:`register_envs` hands the same ids to Gymnasium's registry.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import gymnasium as gym

from tldr_gym.defaults import DEFAULTS
from tldr_gym.envs.pendulum import PendulumEnv
from tldr_gym.envs.reference import ReferenceSpec
from tldr_gym.envs.scenarios import DEFAULT_DISTURBANCE, DEFAULT_FRICTION, friction_torque
from tldr_gym.envs.sensing import SENSING_MODES, SensorModel, measured_info
from tldr_gym.envs.swingup import (
    SWINGUP_ENVS,
    AcrobotSwingupEnv,
    PendulumSwingupEnv,
    SwingupEnv,
    register_swingup_envs,
    swingup_spec,
)
from tldr_gym.envs.tracking_env import TrackingEnv, state_from_observation, wrap_angle
from tldr_gym.envs.two_link import AcrobotEnv, TwoLinkArmEnv
from tldr_gym.envs.wrappers import ObserveParams
from tldr_gym.physics.system import DynamicalSystem

MAX_EPISODE_STEPS = 1000
_VECTOR = "tldr_gym.envs.vector"


@dataclass(frozen=True)
class TrackingEnvSpec:
    """One registered tldr-gym env: its id, class and what the rest of the package reads off it."""

    id: str
    """namespaced, versioned id, e.g. ``tldr_gym/TwoLinkArm-v0``"""
    env_cls: type[TrackingEnv]
    """the env class (its entry point)"""
    system_name: str
    """the closed-form system: ``pendulum``, ``arm`` or ``acrobot``"""
    max_episode_steps: int = MAX_EPISODE_STEPS
    """episode length of the registration (steps of dt = 0.01 s)"""
    vector_entry_point: str | None = None
    """``module:Class`` of the env's :class:`~tldr_gym.envs.vector.TrackingVectorEnv` (what
    ``gym.make_vec(id, n, vectorization_mode="vector_entry_point")`` builds); None: the generic one
    told ``env_cls``"""

    @property
    def name(self) -> str:
        """The id without its namespace (``TwoLinkArm-v0``): folder names of results and checkpoints."""
        return self.id.split("/")[-1]

    @property
    def entry_point(self) -> str:
        return f"{self.env_cls.__module__}:{self.env_cls.__name__}"

    @property
    def vector_creator(self) -> str | Callable[..., Any]:
        """What Gymnasium's registry gets as ``vector_entry_point``."""
        if self.vector_entry_point is not None:
            return self.vector_entry_point
        from tldr_gym.envs.vector import vector_creator

        return vector_creator(self.env_cls)

    @cached_property
    def system(self) -> DynamicalSystem:
        """The env's closed-form system at the default gravity."""
        return self.env_cls.make_system(DEFAULTS.gravity)

    @property
    def rank(self) -> int:
        """r: the number of true weights of the env's model (both rows on the acrobot)."""
        return int(self.system.rank)

    @property
    def n_dof(self) -> int:
        return int(self.system.n_dof)

    @property
    def input_dim(self) -> int:
        """Dimension of the regression input ``x = (sin q, cos q, q', q'')``."""
        return 4 * self.n_dof

    @property
    def n_outputs(self) -> int:
        """Joint torques a model of the env predicts (every joint, the passive ones too)."""
        return self.n_dof

    @property
    def actuated_joints(self) -> tuple[int, ...]:
        return tuple(int(j) for j in self.system.actuated)

    @property
    def tracked_joints(self) -> tuple[int, ...]:
        return tuple(self.env_cls.tracked_joints)

    @property
    def torque_limits(self) -> tuple[float, ...]:
        return tuple(self.env_cls.torque_limits)

    @property
    def default_reference(self) -> ReferenceSpec:
        return self.env_cls.default_reference

    @property
    def joint_names(self) -> tuple[str, ...]:
        """What a person calls each joint (plots and tables)."""
        names = getattr(self.env_cls, "joint_names", None)
        return tuple(names) if names else tuple(f"joint {j + 1}" for j in range(self.n_dof))

    @property
    def fully_actuated(self) -> bool:
        return self.actuated_joints == tuple(range(self.n_dof))


#: The registry: id -> spec, in registration order. Bump an id's version when its dynamics change.
ENVS: dict[str, TrackingEnvSpec] = {}


def register_env(spec: TrackingEnvSpec) -> TrackingEnvSpec:
    """Add ``spec`` to :data:`ENVS` and to Gymnasium's registry (idempotent for the same spec)."""
    if spec.id in ENVS and ENVS[spec.id] != spec:
        raise ValueError(f"env {spec.id!r} is already registered with another spec")
    if not issubclass(spec.env_cls, TrackingEnv):
        raise ValueError(f"env {spec.id!r}: {spec.env_cls!r} is not a TrackingEnv")
    ENVS[spec.id] = spec
    if spec.id not in gym.registry:
        gym.register(
            id=spec.id,
            entry_point=spec.entry_point,
            max_episode_steps=spec.max_episode_steps,
            vector_entry_point=spec.vector_creator,
        )
    return spec


def env_ids() -> tuple[str, ...]:
    return tuple(ENVS)


def env_spec(env_id: str) -> TrackingEnvSpec:
    """The spec of a registered id (an unknown id raises, listing the valid ones)."""
    if env_id not in ENVS:
        raise ValueError(f"unknown env {env_id!r}; valid envs are {', '.join(ENVS)}")
    return ENVS[env_id]


def env_class(env_id: str) -> type[TrackingEnv]:
    """The class behind a registered id (an unknown id raises, listing the valid ones)."""
    return env_spec(env_id).env_cls


def env_spec_of(env: gym.Env) -> TrackingEnvSpec:
    """The registry spec of a (wrapped) tldr-gym env instance."""
    base = env.unwrapped
    gym_spec = getattr(base, "spec", None) or getattr(env, "spec", None)
    if gym_spec is not None and gym_spec.id in ENVS:
        return ENVS[gym_spec.id]
    for spec in ENVS.values():
        if type(base) is spec.env_cls:
            return spec
    raise ValueError(f"{type(base).__name__} is not a registered tldr-gym env; valid envs are {', '.join(ENVS)}")


def register_envs() -> None:
    for spec in (
        TrackingEnvSpec(
            "tldr_gym/Pendulum-v0", PendulumEnv, "pendulum", vector_entry_point=f"{_VECTOR}:PendulumVectorEnv"
        ),
        TrackingEnvSpec("tldr_gym/Acrobot-v0", AcrobotEnv, "acrobot", vector_entry_point=f"{_VECTOR}:AcrobotVectorEnv"),
        TrackingEnvSpec(
            "tldr_gym/TwoLinkArm-v0", TwoLinkArmEnv, "arm", vector_entry_point=f"{_VECTOR}:TwoLinkArmVectorEnv"
        ),
    ):
        register_env(spec)


register_envs()
register_swingup_envs()

#: The registered ids (a view of :data:`ENVS` for code that only needs the names).
ENV_IDS = ENVS

__all__ = [
    "DEFAULT_DISTURBANCE",
    "DEFAULT_FRICTION",
    "ENVS",
    "ENV_IDS",
    "MAX_EPISODE_STEPS",
    "SENSING_MODES",
    "SWINGUP_ENVS",
    "AcrobotEnv",
    "AcrobotSwingupEnv",
    "ObserveParams",
    "PendulumEnv",
    "PendulumSwingupEnv",
    "ReferenceSpec",
    "SensorModel",
    "SwingupEnv",
    "TrackingEnv",
    "TrackingEnvSpec",
    "TwoLinkArmEnv",
    "env_class",
    "env_ids",
    "env_spec",
    "env_spec_of",
    "friction_torque",
    "measured_info",
    "register_env",
    "register_envs",
    "register_swingup_envs",
    "state_from_observation",
    "swingup_spec",
    "wrap_angle",
]
