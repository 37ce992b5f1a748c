"""Task datasets of the closed-form systems on grids (env rollouts: :mod:`tldr_gym.training.transitions`).

Inputs follow the paper: the dipole's position, or ``(sin q, cos q, q', q'')`` per joint for the
dynamical systems; targets are the potential or the joint torques. The acrobot's target is the
paper's scalar elbow torque ``tau2`` (``rows="elbow"``) or both rows, the first being the passive
constraint ``0 = Y1(x) w`` (``rows="both"``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tldr_gym.meta.interface import TaskData
from tldr_gym.physics import (
    SYSTEM_NAMES,
    Dipole,
    DynamicalSystem,
    Pendulum,
    TaskLinearSystem,
    acrobot,
    arm,
)
from tldr_gym.physics.parameters import check_split

ROWS = ("elbow", "both")

#: The paper's training-task counts (T = 9 for the dipole, 8 for the arm).
DEFAULT_TRAIN_TASKS = {"dipole": 9, "pendulum": 9, "acrobot": 9, "arm": 8}
DEFAULT_TEST_TASKS = {"dipole": 4, "pendulum": 10, "acrobot": 10, "arm": 10}


def check_system_name(name: str) -> str:
    if name not in SYSTEM_NAMES:
        raise ValueError(f"unknown system {name!r}; valid systems are {', '.join(SYSTEM_NAMES)}")
    return name


def experiment_system(name: str, damping: bool | None = None, rows: str = "elbow") -> TaskLinearSystem:
    """The closed-form system of an experiment. Defaults: the paper's ranks (dipole r=2, pendulum
    r=3 with damping, acrobot tau2 r=3 without damping, arm r=5 without damping)."""
    check_system_name(name)
    if rows not in ROWS:
        raise ValueError(f"rows must be one of {', '.join(ROWS)}, got {rows!r}")
    if name == "dipole":
        return Dipole()
    if name == "pendulum":
        return Pendulum(damping=True if damping is None else damping)
    if name == "acrobot":
        return acrobot(damping=False if damping is None else damping, rows=rows)
    return arm(damping=False if damping is None else damping)


@dataclass(frozen=True)
class StateBox:
    """Where the dynamical systems' regression inputs are drawn: uniform joint angles,
    velocities and accelerations."""

    angle: float = np.pi
    """angles in [-angle, angle] (rad)"""
    velocity: float = 2.0
    """velocities in [-velocity, velocity] (rad/s)"""
    acceleration: float = 5.0
    """accelerations in [-acceleration, acceleration] (rad/s^2)"""

    def sample(self, rng: np.random.Generator, n: int, n_dof: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q = rng.uniform(-self.angle, self.angle, size=(n, n_dof))
        qd = rng.uniform(-self.velocity, self.velocity, size=(n, n_dof))
        qdd = rng.uniform(-self.acceleration, self.acceleration, size=(n, n_dof))
        return q, qd, qdd


def grid_tasks(
    system_name: str,
    split: str = "train",
    n_tasks: int | None = None,
    n_points: int = 400,
    seed: int = 0,
    damping: bool | None = None,
    rows: str = "elbow",
    states: StateBox | None = None,
) -> list[TaskData]:
    """Task datasets of a closed-form system, every draw from ``np.random.default_rng(seed)``.

    The dipole uses the authors' set-up: the 9 training tasks on the 20 x 20 training grid
    (``split="train"``), the 4 test tasks on the test grid (``"test"``), or ``n_tasks`` draws
    from the out-of-range bands on the test grid (``"ood"``); ``n_points`` must then be a square.
    The dynamical systems draw ``n_tasks`` parameter sets from ``split`` and ``n_points`` states
    per task from ``states``.
    """
    check_split(split)
    system = experiment_system(system_name, damping, rows)
    if n_points < 1:
        raise ValueError(f"n_points = {n_points!r} is invalid; valid range is integers >= 1")
    rng = np.random.default_rng(seed)
    if system_name == "dipole":
        n = round(float(np.sqrt(n_points)))
        if n * n != n_points:
            raise ValueError(f"the dipole grid needs a square n_points, got {n_points}")
        if split == "train":
            params, x = Dipole.train_tasks(), Dipole.train_grid(n)
        elif split == "test":
            params, x = Dipole.test_tasks(), Dipole.test_grid(n)
        else:
            k = n_tasks if n_tasks is not None else DEFAULT_TEST_TASKS["dipole"]
            params, x = [system.distribution.sample(rng, "ood") for _ in range(k)], Dipole.test_grid(n)
        if n_tasks is not None and split != "ood":
            if n_tasks > len(params):
                raise ValueError(f"the dipole has {len(params)} {split} tasks, asked for {n_tasks}")
            params = params[:n_tasks]
        return [TaskData(x, system.targets(p, x), system.weights(p), p) for p in params]
    k = (
        n_tasks
        if n_tasks is not None
        else (DEFAULT_TRAIN_TASKS if split == "train" else DEFAULT_TEST_TASKS)[system_name]
    )
    if k < 1:
        raise ValueError(f"n_tasks = {k!r} is invalid; valid range is integers >= 1")
    assert isinstance(system, DynamicalSystem)  # every system but the dipole
    box = states or StateBox()
    tasks = []
    for _ in range(k):
        p = system.distribution.sample(rng, split)
        x = system.inputs(*box.sample(rng, n_points, system.n_dof))
        tasks.append(TaskData(x, system.targets(p, x), system.weights(p), p))
    return tasks


def relative_mse(pred: np.ndarray, y: np.ndarray) -> float:
    """MSE divided by the mean squared target."""
    y = np.asarray(y, dtype=np.float64)
    return float(np.mean((np.asarray(pred) - y) ** 2) / max(float(np.mean(y**2)), 1e-300))


def draw_shots(rng: np.random.Generator, n_points: int, shots: int) -> np.ndarray:
    if shots > n_points:
        raise ValueError(f"shots = {shots} exceeds the {n_points} points of the task")
    return rng.choice(n_points, size=shots, replace=False)


__all__: Sequence[str] = [
    "DEFAULT_TEST_TASKS",
    "DEFAULT_TRAIN_TASKS",
    "ROWS",
    "StateBox",
    "check_system_name",
    "draw_shots",
    "experiment_system",
    "grid_tasks",
    "relative_mse",
]
