"""Task datasets: closed-form systems on grids, and rollouts of the envs under multisine torques.

Inputs follow the paper: the dipole's position, or ``(sin q, cos q, q', q'')`` per joint for the
dynamical systems; targets are the potential or the joint torques. The acrobot's target is the
paper's scalar elbow torque ``tau2`` (``rows="elbow"``) or both rows, the first being the passive
constraint ``0 = Y1(x) w`` (``rows="both"``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tldr_gym.meta.base import TaskData
from tldr_gym.physics import SYSTEM_NAMES, Dipole, Pendulum, TaskLinearSystem, acrobot, arm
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
        n = int(round(np.sqrt(n_points)))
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
    k = n_tasks if n_tasks is not None else (DEFAULT_TRAIN_TASKS if split == "train" else DEFAULT_TEST_TASKS)[system_name]
    if k < 1:
        raise ValueError(f"n_tasks = {k!r} is invalid; valid range is integers >= 1")
    box = states or StateBox()
    tasks = []
    for _ in range(k):
        p = system.distribution.sample(rng, split)
        x = system.inputs(*box.sample(rng, n_points, system.n_dof))
        tasks.append(TaskData(x, system.targets(p, x), system.weights(p), p))
    return tasks


@dataclass(frozen=True)
class Multisine:
    """An exciting open-loop policy: per actuated joint a sum of sinusoids with random
    frequencies and phases, its amplitude a fraction of the torque limit."""

    n_components: int = 5
    """sinusoids per joint"""
    min_frequency: float = 0.2
    """lowest frequency (Hz)"""
    max_frequency: float = 2.0
    """highest frequency (Hz)"""
    amplitude: float = 0.5
    """peak torque as a fraction of the limit"""

    def sample(self, rng: np.random.Generator, limits: np.ndarray):
        k = (len(limits), self.n_components)
        omega = 2 * np.pi * rng.uniform(self.min_frequency, self.max_frequency, size=k)
        phase = rng.uniform(0, 2 * np.pi, size=k)
        weights = rng.dirichlet(np.ones(self.n_components), size=len(limits))
        amp = self.amplitude * limits[:, None] * weights

        def torque(t: float) -> np.ndarray:
            return np.sum(amp * np.sin(omega * t + phase), axis=1)

        return torque


def env_tasks(
    env_id: str,
    n_tasks: int,
    steps_per_task: int,
    seed: int,
    split: str = "train",
    rows: str = "elbow",
    policy: Multisine | None = None,
) -> list[TaskData]:
    """Rollouts of a tldr-gym env under seeded multisine torques, one task per episode.

    ``x`` is ``info["model_input"]`` and ``y`` the joint torques (the Acrobot's elbow torque
    for ``rows="elbow"``, both rows, the passive one 0, for ``rows="both"``). Diverged
    transitions are skipped and the episode restarts with the same parameters. ``true_weights``
    matches ``y``: ``V*(x) w* = y`` with ``V*`` the env's system (or the elbow row of it).
    """
    from tldr_gym.envs import env_class

    cls = env_class(env_id)
    check_split(split)
    if rows not in ROWS:
        raise ValueError(f"rows must be one of {', '.join(ROWS)}, got {rows!r}")
    for name, v in (("n_tasks", n_tasks), ("steps_per_task", steps_per_task)):
        if not (isinstance(v, (int, np.integer)) and v >= 1):
            raise ValueError(f"{name} = {v!r} is invalid; valid range is integers >= 1")
    policy = policy or Multisine()
    env = cls(split=split)
    elbow_only = rows == "elbow" and env_id.endswith("Acrobot-v0")
    elbow = acrobot(damping=True, gravity=env.gravity, rows="elbow") if elbow_only else None
    rng = np.random.default_rng(seed)
    tasks = []
    try:
        for t in range(n_tasks):
            _, info = env.reset(seed=int(rng.integers(2**31)))
            params = info["params"]
            torque = policy.sample(rng, np.asarray(env.torque_limits, dtype=np.float64))
            xs, ys = [], []
            time, restarts = 0.0, 0
            while len(xs) < steps_per_task:
                _, _, _, truncated, info = env.step(torque(time))
                time += env.dt
                if info["diverged"]:
                    restarts += 1
                    if restarts > 10 * steps_per_task:
                        raise RuntimeError(f"{env_id}: the rollout of task {t} keeps diverging")
                    env.reset(seed=int(rng.integers(2**31)), options={"params": params.as_dict()})
                    continue
                xs.append(info["model_input"])
                ys.append(info["joint_torque"][1:2] if elbow_only else info["joint_torque"])
            w = elbow.weights(params) if elbow is not None else info["true_weights"]
            tasks.append(TaskData(np.array(xs), np.array(ys), np.asarray(w, dtype=np.float64).copy(), params))
    finally:
        env.close()
    return tasks


def relative_mse(pred: np.ndarray, y: np.ndarray) -> float:
    """MSE divided by the mean squared target."""
    y = np.asarray(y, dtype=np.float64)
    return float(np.mean((np.asarray(pred) - y) ** 2) / max(float(np.mean(y**2)), 1e-300))


def draw_shots(rng: np.random.Generator, n_points: int, shots: int) -> np.ndarray:
    if shots > n_points:
        raise ValueError(f"shots = {shots} exceeds the {n_points} points of the task")
    return rng.choice(n_points, size=shots, replace=False)


def system_dims(system: TaskLinearSystem) -> tuple[int, int, int]:
    return system.input_dim, system.n_outputs, system.rank


__all__: Sequence[str] = [
    "DEFAULT_TEST_TASKS",
    "DEFAULT_TRAIN_TASKS",
    "Multisine",
    "StateBox",
    "draw_shots",
    "env_tasks",
    "experiment_system",
    "grid_tasks",
    "relative_mse",
]
