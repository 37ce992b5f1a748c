"""Closed-form physics: parameters, true features ``V*(x)``, true weights ``w*`` and dynamics.

NumPy only: nothing here imports MuJoCo, Gymnasium or torch.
"""

from collections.abc import Callable

from tldr_gym.physics.dipole import Dipole, DipoleParams
from tldr_gym.physics.parameters import SPLITS, ParamDistribution, ParamRange, PhysicalParams
from tldr_gym.physics.pendulum import Pendulum, PendulumParams
from tldr_gym.physics.system import DynamicalSystem, TaskLinearSystem
from tldr_gym.physics.two_link import TwoLink, TwoLinkParams, acrobot, arm

SYSTEM_NAMES = ("dipole", "pendulum", "acrobot", "arm")


def make_system(name: str, **kwargs) -> TaskLinearSystem:
    """The closed-form system called ``name`` (one of :data:`SYSTEM_NAMES`)."""
    factories: dict[str, Callable[..., TaskLinearSystem]] = {
        "dipole": Dipole,
        "pendulum": Pendulum,
        "acrobot": acrobot,
        "arm": arm,
    }
    if name not in factories:
        raise ValueError(f"unknown system {name!r}; valid systems are {', '.join(SYSTEM_NAMES)}")
    return factories[name](**kwargs)


__all__ = [
    "SPLITS",
    "SYSTEM_NAMES",
    "Dipole",
    "DipoleParams",
    "DynamicalSystem",
    "ParamDistribution",
    "ParamRange",
    "Pendulum",
    "PendulumParams",
    "PhysicalParams",
    "TaskLinearSystem",
    "TwoLink",
    "TwoLinkParams",
    "acrobot",
    "arm",
    "make_system",
]
