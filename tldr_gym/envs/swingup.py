"""Swing-up and balance: the pendulum and the acrobot start hanging and must reach upright and stay.

The swing-up envs are the tracking envs with one fixed goal: every joint at its upright angle
(the reference is that constant), the chain hanging at rest at the start. Everything else is the
tracking env's: the parameter splits, the sensing modes and sensor levels, friction and
disturbance, the divergence test, ``info`` (``tracking_error`` is the wrapped error to upright).
:data:`SWINGUP_ENVS` is their registry, apart from the tracking envs' (what reads
:data:`~tldr_gym.envs.ENVS` is about tracking).

Success is RealAIGym's (dfki-ric-underactuated-lab/double_pendulum): the state reaches the goal
tolerance :data:`GOAL_TOLERANCE` of upright (wrapped angles 0.1 rad, velocities 0.5 rad/s) by
``swingup_time``, and from then on the tip stays above :data:`BALANCE_HEIGHT` of the chain's reach
(RealAIGym's height criterion) to the end of the episode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from tldr_gym.envs.pendulum import PendulumEnv
from tldr_gym.envs.reference import UserReference
from tldr_gym.envs.tracking_env import TrackingEnv, _Episode, _real_number, parameter_docs, wrap_angle
from tldr_gym.envs.two_link import AcrobotEnv

GOAL_TOLERANCE = (0.1, 0.5)
"""(angle, velocity): the goal region, per joint: wrapped angle error below 0.1 rad and speed
below 0.5 rad/s (RealAIGym's robustness criteria, eps = (0.1, 0.1, 0.5, 0.5) on the acrobot)"""
BALANCE_HEIGHT = 0.9
"""once upright, the tip must stay above this share of the chain's reach (its links' summed
length): RealAIGym's height criterion; on the pendulum, within acos(-0.9) of upright (0.451 rad)"""
SWINGUP_TIME = 8.0
"""default deadline to reach the goal (s): two of the episode's ten seconds are left to balance"""
EPISODE_STEPS = 1000


def upright_table(t: np.ndarray, upright: tuple[float, ...]) -> np.ndarray:
    """The constant goal as a reference table: every joint at ``upright``, at rest."""
    table = np.zeros((len(t), 3, len(upright)))
    table[:, 0] = upright
    return table


class SwingupEnv(TrackingEnv):
    """The swing-up task on a tracking env's chain (a mixin: list it before the chain's env class).

    Subclasses set ``upright`` (every joint's angle at the goal) and ``torque_limits``.
    """

    upright: ClassVar[tuple[float, ...]]
    start_noise: float = 0.05

    def __init__(self, *args: Any, swingup_time: float = SWINGUP_TIME, **kwargs: Any):
        if kwargs.get("reference") is not None:
            raise ValueError(
                f"reference = {kwargs['reference']!r} is invalid for a swing-up env: its goal is upright, "
                "valid is None (track references with the tracking envs)"
            )
        kwargs["reference"] = UserReference(partial(upright_table, upright=self.upright))
        super().__init__(*args, **kwargs)
        duration = EPISODE_STEPS * self.dt
        self.swingup_time = _real_number(
            "swingup_time", swingup_time, f"(0, {duration:g}] (s, within the episode)", positive=True, at_most=duration
        )
        n = self.n_dof
        self.observation_space = gym.spaces.Box(
            np.concatenate([-np.ones(2 * n), np.full(n, -np.inf)]),
            np.concatenate([np.ones(2 * n), np.full(n, np.inf)]),
            dtype=np.float64,
        )
        self._progress = SwingupProgress(self.swingup_time)

    def _plan_episode(self, rng: np.random.Generator, options: Any) -> _Episode:
        episode = super()._plan_episode(rng, options)
        qpos = episode.qpos.copy()
        qpos[self._tracked] -= episode.table[0, 0]  # hanging plus the start offsets, not upright plus them
        return episode._replace(qpos=qpos)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = super().reset(seed=seed, options=options)
        self._progress = SwingupProgress(self.swingup_time)
        info.update(self._progress.info())
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        q, qd = self.data.qpos, self.data.qvel
        goal_angle, goal_speed = GOAL_TOLERANCE
        error = np.abs(wrap_angle(q - np.asarray(self.upright)))
        at_goal = bool(np.all(error < goal_angle) and np.all(np.abs(qd) < goal_speed))
        self._progress.update(self._step_count * self.dt, at_goal, self.tip_height() >= BALANCE_HEIGHT * self.reach())
        info.update(self._progress.info())
        return obs, reward, terminated, truncated, info

    def _apply_params(self, params: Any) -> None:
        super()._apply_params(params)
        self._lengths = [link.length for link in self.links(params)]  # read by every step's tip height

    def reach(self) -> float:
        """The chain's summed link length this episode (m)."""
        return float(sum(self._episode_lengths()))

    def tip_height(self) -> float:
        """The tip's height above the base (m; ``reach()`` upright, ``-reach()`` hanging)."""
        lengths = self._episode_lengths()
        phi = np.cumsum(self.data.qpos)
        return float(-sum(length * math.cos(a) for length, a in zip(lengths, phi)))

    def _episode_lengths(self) -> list[float]:
        if self.params is None:
            raise RuntimeError("call reset() before reach() or tip_height()")
        return self._lengths

    def _observation(self, ref, q, qd, ref_rows=None):
        return super()._observation(ref, q, qd, ref_rows)[: 3 * self.n_dof]

    def _measured_observation(self, ref, q, qd, info):
        return super()._measured_observation(ref, q, qd, info)[: 3 * self.n_dof]


@dataclass
class SwingupProgress:
    """An episode's swing-up so far: when it first reached the goal, and whether it stayed up since."""

    swingup_time: float
    time_to_upright: float = math.inf
    fell: bool = False

    def update(self, time: float, at_goal: bool, above: bool) -> None:
        if math.isinf(self.time_to_upright):
            if at_goal:
                self.time_to_upright = time
        elif not above:
            self.fell = True

    @property
    def success(self) -> bool:
        return self.time_to_upright <= self.swingup_time and not self.fell

    def info(self) -> dict[str, Any]:
        """``time_to_upright`` (s; inf until reached), ``balanced`` (up since then) and ``success``
        (up by the deadline and since: at the episode's last step, its result)."""
        reached = not math.isinf(self.time_to_upright)
        return {"time_to_upright": self.time_to_upright, "balanced": reached and not self.fell, "success": self.success}


_SWINGUP_DOC = """
    ## Description
    {what} simulated with MuJoCo, starting hanging at rest (``q = 0``) with physical parameters
    drawn anew every episode: swing it up to upright and balance it there. The chain, its
    parameters, sensing modes and scenarios are those of ``{tracking}``; the goal is fixed.

    ## Action Space
    {action}

    ## Observation Space
    ``Box(({obs},), float64)``: ``cos q``, ``sin q`` of every joint, then ``q'`` (rad/s), as
    Gymnasium's Acrobot-v1 (no reference: the goal is fixed). With ``sensing="realistic"``, the
    measured state.

    ## Rewards
    ``-(|e|^2 + 0.1 |q'|^2) - 1e-3 |tau / limit|^2`` with ``e`` the wrapped angle errors to
    upright after the step: Gymnasium's Pendulum-v1 cost on every joint.

    ## Starting State
    Every joint at a uniform angle in [-0.05, 0.05] rad (``start_noise``) of hanging, at rest.

    ## Episode End
    No termination (as Pendulum-v1 and dm_control's swing-up tasks): the episode runs 1000 steps
    (10 s, ``max_episode_steps`` of the registration), or is truncated at once if the state
    diverges (as in the tracking envs, ``info["diverged"]``).

    ## Success
    ``info["time_to_upright"]``: the first time (s) the state was within
    :data:`GOAL_TOLERANCE` of upright (every wrapped angle error below 0.1 rad, every speed below
    0.5 rad/s; inf until then); ``info["balanced"]``: reached, and since then the tip has stayed
    above :data:`BALANCE_HEIGHT` (0.9) of the chain's reach; ``info["success"]``: reached by
    ``swingup_time`` (default 8 s) and balanced since. At the last step it is the episode's result
    (RealAIGym's swing-up success, with its robustness tolerances).

    ## Physical parameters
    As ``{tracking}``'s (``split``, ``params``, ``reset(options={{"params": ...}})``):

    {{param_table}}

    ## Arguments
    Those of ``{tracking}`` but ``reference`` (only None: the goal is upright), and
    ``swingup_time`` (s, in (0, 10]). Bad values raise ``ValueError`` naming them.

    {{scenario_doc}}

    ## Version History
    * v0: initial release.
"""


@parameter_docs
class PendulumSwingupEnv(SwingupEnv, PendulumEnv):
    __doc__ = _SWINGUP_DOC.format(
        what="An actuated pendulum (hinge about +y)",
        tracking="tldr_gym/Pendulum-v0",
        action=(
            "``Box(-2, 2, (1,), float32)``: the pivot torque in N m. The limit is below the gravity torque "
            "``m g l_c`` of every train and test pendulum (2.35 to 5.9 N m) and of most ood ones (1.0 to "
            "8.6 N m), so it must pump energy, as in Gymnasium's Pendulum-v1 (2 N m against its 5 N m)."
        ),
        obs=3,
    )
    upright = (math.pi,)
    tracked_joints = (0,)
    torque_limits = (2.0,)


@parameter_docs
class AcrobotSwingupEnv(SwingupEnv, AcrobotEnv):
    __doc__ = _SWINGUP_DOC.format(
        what="The acrobot (two links, only the elbow actuated)",
        tracking="tldr_gym/Acrobot-v0",
        action=(
            "``Box(-30, 30, (1,), float32)``: the elbow torque in N m (the tracking env's limit, about 7x "
            "the elbow's largest gravity torque, as on RealAIGym's acrobot). Upright is ``q1 = pi, q2 = 0``."
        ),
        obs=6,
    )
    upright = (math.pi, 0.0)
    tracked_joints: ClassVar[tuple[int, ...]] = (0, 1)  # every joint: the goal is the whole state
    torque_limits = (30.0,)


@dataclass(frozen=True)
class SwingupEnvSpec:
    """One registered swing-up env: its id, class, and the tracking env whose models it uses."""

    id: str
    env_cls: type[SwingupEnv]
    tracking_id: str
    """the tracking env of the same chain: its checkpoints (the same system) serve here"""

    @property
    def name(self) -> str:
        return self.id.split("/")[-1]


SWINGUP_ENVS: dict[str, SwingupEnvSpec] = {}


def register_swingup_envs() -> None:
    """Add the swing-up envs to :data:`SWINGUP_ENVS` and Gymnasium's registry (idempotent).

    No ``vector_entry_point``: ``gym.make_vec`` steps them with Gymnasium's sync (or async) vector env."""
    for spec in (
        SwingupEnvSpec("tldr_gym/PendulumSwingup-v0", PendulumSwingupEnv, "tldr_gym/Pendulum-v0"),
        SwingupEnvSpec("tldr_gym/AcrobotSwingup-v0", AcrobotSwingupEnv, "tldr_gym/Acrobot-v0"),
    ):
        SWINGUP_ENVS[spec.id] = spec
        if spec.id not in gym.registry:
            entry = f"{spec.env_cls.__module__}:{spec.env_cls.__name__}"
            gym.register(id=spec.id, entry_point=entry, max_episode_steps=EPISODE_STEPS)


def swingup_spec(env_id: str) -> SwingupEnvSpec:
    """The spec of a registered swing-up id (an unknown id raises, listing the valid ones)."""
    if env_id not in SWINGUP_ENVS:
        raise ValueError(f"unknown swing-up env {env_id!r}; valid are {', '.join(SWINGUP_ENVS)}")
    return SWINGUP_ENVS[env_id]
