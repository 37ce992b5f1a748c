"""What the RL baselines see and how their actions become torques, at training and evaluation.

Observation (:class:`RLInterface`, ``history = H``): the env's own observation ``(cos q, sin q,
q', q_ref, q'_ref, q''_ref)``, the tracked joints' errors ``wrap(q_ref - q) / error_scale`` and
``(q'_ref - q') / (10 error_scale)`` (the reference restated as the error a feedback law acts on:
a network finds a wrapped angle difference hard to compute from cosines and sines), then the
last ``H`` transitions, newest first. Transition ``j`` (``j = 1..H`` steps back) is the
inverse-dynamics sample an adaptive controller learns from:

    ``(cos q_{t-j}, sin q_{t-j}, q'_{t-j}, (q'_{t-j+1} - q'_{t-j}) / (dt * acc_scale), tau_{t-j} / limit, 1)``

(the joint state, its finite-difference acceleration scaled by ``1 / acc_scale`` (rad/s^2), the
torque sent, in units of the torque limit, and a flag that the slot holds a transition). The
slots not filled yet at the start of an episode are zeros, flag 0. It is all read off the
observations and the policy's own torques (realistic sensing: the measured observation and the
command), so a policy can infer the episode's parameters implicitly from it, as rapid motor
adaptation policies do.

Action: the policy's ``a`` in ``[-1, 1]^m`` (clipped there) becomes the torque

- history policy (``residual = False``): ``tau = action_fraction * limit * a``;
- residual policy (``residual = True``): ``tau = tau_nominal(obs) + action_fraction * limit * a``,
  with ``tau_nominal`` the ``nominal`` method's computed torque / PFL (the true features at the
  training-mean parameters), so the correction is bounded by ``action_fraction`` of the limit
  (:data:`RESIDUAL_FRACTION` = 0.05: the oracle's torque differs from the nominal one by at most
  3.1 % of the limit over five validation episodes of each env);

and ``tau`` is clipped to the limits. A non-finite ``a`` is taken as zero (the nominal torque, or
none) and counted as a fallback.

:class:`RLInterfaceState` holds this for ``n`` episodes at once; :class:`RLObservation` (the
Gymnasium wrapper the policies train in) and the benchmark's policies
(:class:`HistoryRLPolicy`, and :class:`~tldr_gym.policies.batched_learned.BatchedHistoryRLPolicy`
for a batch) all run it, so an action at evaluation is computed exactly as in training.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from tldr_gym.policies.policy import BasePolicy

if TYPE_CHECKING:  # Numba: imported where a policy acts, not by the CLI's --help
    from tldr_gym.policies.rl_actor import NumpyActor

#: transitions of history in the policy's observation (default)
HISTORY = 8
#: the residual policy's bound on its correction, a fraction of the torque limit
RESIDUAL_FRACTION = 0.05
#: the history policy's torque range, a fraction of the limit (the oracle's torques stay within
#: 17 % of the limit at the 95th percentile on the validation episodes)
HISTORY_FRACTION = 0.5
#: finite-difference accelerations enter the history divided by this (rad/s^2)
ACC_SCALE = 10.0
#: tracking errors enter the observation divided by this (rad)
ERROR_SCALE = 0.01


@dataclass(frozen=True)
class RLInterface:
    """The observation and action of an RL baseline (saved in its checkpoint)."""

    history: int = HISTORY
    """transitions of history in the observation (0: the env's observation alone)"""
    residual: bool = False
    """the action corrects the nominal computed torque (else it is the torque)"""
    action_fraction: float = HISTORY_FRACTION
    """the action's range as a fraction of the torque limit (residual: the correction's bound)"""
    acc_scale: float = ACC_SCALE
    """finite-difference accelerations enter the history divided by this (rad/s^2)"""
    error_scale: float = ERROR_SCALE
    """tracking errors enter the observation divided by this (rad; velocity errors by 10 x it, rad/s)"""

    def __post_init__(self) -> None:
        if not (isinstance(self.history, int) and not isinstance(self.history, bool) and self.history >= 0):
            raise ValueError(f"history = {self.history!r} is invalid; valid range is integers >= 0")
        if not isinstance(self.residual, bool):
            raise ValueError(f"residual = {self.residual!r} is invalid; valid values are True and False")
        for name in ("action_fraction", "acc_scale", "error_scale"):
            value = getattr(self, name)
            if not (
                isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0
            ):
                raise ValueError(f"{name} = {value!r} is invalid; valid range is (0, inf)")
        if self.action_fraction > 1:
            raise ValueError(f"action_fraction = {self.action_fraction!r} is invalid; valid range is (0, 1]")

    @classmethod
    def default(cls, residual: bool, history: int = HISTORY) -> RLInterface:
        return cls(history, residual, RESIDUAL_FRACTION if residual else HISTORY_FRACTION)

    def replace(self, **changes: Any) -> RLInterface:
        return dataclasses.replace(self, **changes)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: Any) -> RLInterface:
        if not isinstance(data, Mapping) or set(data) != {f for f in cls.__dataclass_fields__}:
            raise ValueError(f"interface {data!r} is invalid; it must hold exactly {sorted(cls.__dataclass_fields__)}")
        return cls(**data)

    @staticmethod
    def entry_dim(n_dof: int, n_actions: int) -> int:
        """Numbers per transition of history: state, acceleration, torque, flag."""
        return 4 * n_dof + n_actions + 1

    def obs_dim(self, env_obs_dim: int, n_dof: int, n_actions: int, n_tracked: int) -> int:
        return env_obs_dim + 2 * n_tracked + self.history * self.entry_dim(n_dof, n_actions)

    def spaces(self, env: Any) -> tuple[gym.spaces.Box, gym.spaces.Box]:
        """The policy's observation and action spaces for ``env`` (a tldr-gym env, or its vector env)."""
        base = _single(env)
        m = len(base.torque_limits)
        d = self.obs_dim(int(base.observation_space.shape[0]), base.n_dof, m, len(base.tracked_joints))
        obs = gym.spaces.Box(-np.inf, np.inf, (d,), dtype=np.float32)
        return obs, gym.spaces.Box(-1.0, 1.0, (m,), dtype=np.float32)


def _single(env: Any) -> Any:
    """The tldr-gym env behind ``env`` (a sub-env of a vector env)."""
    base = getattr(env, "unwrapped", env)
    envs = getattr(base, "envs", None)
    return envs[0].unwrapped if envs else base


class RLInterfaceState:
    """:class:`RLInterface` running for ``n`` episodes: the histories and the torque map.

    ``start(obs)`` at a reset; per step ``features(obs)`` (the policy's input), ``torque(a, obs)``
    (the torque to send), then ``advance(next_obs, torque)`` once the step is taken. Rows are
    independent: episode ``i`` of a batch gets what it gets alone."""

    def __init__(self, interface: RLInterface, env: Any, n: int = 1):
        from tldr_gym.controllers.baselines import classical_controller
        from tldr_gym.defaults import DEFAULTS
        from tldr_gym.policies.batched import BatchedTrackingController

        base = _single(env)
        self.interface = interface
        self.n = int(n)
        self.n_dof = int(base.n_dof)
        self.limits = np.asarray(base.torque_limits, dtype=np.float64)
        self.dt = float(base.dt)
        self.env_obs_dim = int(base.observation_space.shape[0])
        self.tracked = list(base.tracked_joints)
        self.scale = interface.action_fraction * self.limits
        # the residual's nominal computed torque: one episode's controller (its compiled laws) for one
        # row, the batched one for a batch; the two agree to round-off (measured 6e-17 of the limits)
        self.nominal: Any = None
        if interface.residual:
            # the base it was trained with: the ideal-sensing design, in either sensing mode
            nominal = classical_controller("nominal", base, bandwidth=DEFAULTS.bandwidth)
            self.nominal = nominal if self.n == 1 else BatchedTrackingController.from_controller(nominal, self.n)
        self._inv = 1.0 / (self.dt * interface.acc_scale)
        self._entry = interface.entry_dim(self.n_dof, len(self.limits))
        self.buffer = np.zeros((self.n, interface.history, self._entry))
        self._prev = np.zeros((self.n, 3 * self.n_dof))
        self.fallbacks = np.zeros(self.n, dtype=np.int64)

    def _check(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape != (self.n, self.env_obs_dim):
            raise ValueError(f"observations must have shape {(self.n, self.env_obs_dim)}, got {obs.shape}")
        return obs

    def start(self, obs: np.ndarray) -> None:
        obs = self._check(obs)
        self.buffer[:] = 0.0
        self._prev = obs[:, : 3 * self.n_dof].copy()
        self.fallbacks = np.zeros(self.n, dtype=np.int64)
        if self.nominal is not None:
            self.nominal.reset({})

    def advance(self, obs: np.ndarray, torque: np.ndarray) -> None:
        """Record the transition from the previous observation under ``torque`` to ``obs``."""
        obs = self._check(obs)
        if self.interface.history:
            n = self.n_dof
            state = obs[:, : 3 * n]
            acc = (state[:, 2 * n :] - self._prev[:, 2 * n :]) * self._inv
            entry = np.concatenate(
                [self._prev, acc, np.asarray(torque, dtype=np.float64) / self.limits, np.ones((self.n, 1))], axis=1
            )
            self.buffer[:, 1:] = self.buffer[:, :-1].copy()
            self.buffer[:, 0] = entry
        self._prev = obs[:, : 3 * self.n_dof].copy()

    def features(self, obs: np.ndarray) -> np.ndarray:
        """The policy's observations (n, obs_dim): ``obs`` and the history, newest first, in
        float32 (what the policy's network computes in)."""
        obs = self._check(obs)
        n, k = self.n_dof, len(self.tracked)
        q = np.arctan2(obs[:, n : 2 * n], obs[:, :n])[:, self.tracked]
        ref = obs[:, 3 * n :]
        scale = self.interface.error_scale
        error = ((ref[:, :k] - q + np.pi) % (2 * np.pi) - np.pi) / scale
        rate = (ref[:, k : 2 * k] - obs[:, 2 * n : 3 * n][:, self.tracked]) / (10 * scale)
        return np.concatenate([obs, error, rate, self.buffer.reshape(self.n, -1)], axis=1).astype(np.float32)

    def torque(self, action: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """The torques (n, m) for the policy's actions (n, m) at observations ``obs``."""
        a = np.asarray(action, dtype=np.float64).reshape(self.n, len(self.limits))
        bad = np.asarray(~np.isfinite(a).all(axis=1))
        if bad.any():
            self.fallbacks += bad
            a = np.where(bad[:, None], 0.0, a)
        tau = self.scale * np.clip(a, -1.0, 1.0)
        if self.nominal is not None:
            obs = self._check(obs)
            tau = tau + (self.nominal.act_observation(obs[0])[None] if self.n == 1 else self.nominal.act(obs))
        return np.minimum(np.maximum(tau, -self.limits), self.limits)

    def act(self, actor: NumpyActor, obs: np.ndarray, last: np.ndarray | None) -> np.ndarray:
        """One control step for observations ``obs`` (n, obs_dim): the history advanced by the
        torques ``last`` sent at the previous step (None: the episode starts), the ``actor``'s
        deterministic actions for every row at once, the torques (n, m). Each row's action is bit
        for bit what the episode gets alone (:class:`~tldr_gym.policies.rl_actor.NumpyActor`)."""
        if last is None:
            self.start(obs)
        else:
            self.advance(obs, last)
        return self.torque(actor.predict(self.features(obs)), obs)


class RLObservation(gym.Wrapper):
    """The env as an RL baseline sees it (:class:`RLInterface`): actions in ``[-1, 1]^m``,
    observations with the history; ``reward_scale`` multiplies the env's reward (training only);
    ``info["torque"]`` is the torque sent."""

    def __init__(self, env: gym.Env, interface: RLInterface, reward_scale: float = 1.0):
        super().__init__(env)
        self.interface = interface
        self.reward_scale = float(reward_scale)
        self.state = RLInterfaceState(interface, env, 1)
        self.observation_space, self.action_space = interface.spaces(env)
        self._obs: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs = np.asarray(obs, dtype=np.float64)[None]
        self.state.start(self._obs)
        return self.state.features(self._obs)[0], info

    def step(self, action):
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        tau = self.state.torque(np.asarray(action)[None], self._obs)
        obs, reward, terminated, truncated, info = self.env.step(tau[0])
        self._obs = np.asarray(obs, dtype=np.float64)[None]
        self.state.advance(self._obs, tau)
        info["torque"] = tau[0]
        return self.state.features(self._obs)[0], self.reward_scale * float(reward), terminated, truncated, info


class HistoryRLPolicy(BasePolicy):
    """A benchmark policy from a stable-baselines3 policy over :class:`RLInterface` (one
    episode): its deterministic action, computed in float64 by
    :class:`~tldr_gym.policies.rl_actor.NumpyActor` (stable-baselines3's own
    ``predict(deterministic=True)`` to float32 round-off)."""

    def __init__(self, model: Any, interface: RLInterface, env: Any):
        from tldr_gym.policies.rl_actor import NumpyActor  # Numba: where a policy acts, not in --help

        self.model = model
        self.actor = NumpyActor(model)
        self.interface = interface
        self.env = env
        self.state = RLInterfaceState(interface, env, 1)
        self._last: np.ndarray | None = None

    def reset(self, info: Mapping[str, Any]) -> None:
        self._last = None
        self.state.fallbacks = np.zeros(1, dtype=np.int64)

    def act(self, obs: np.ndarray) -> np.ndarray:
        self._last = self.state.act(self.actor, np.asarray(obs, dtype=np.float64)[None], self._last)
        return self._last[0].copy()

    def diagnostics(self) -> dict[str, Any]:
        return {"fallbacks": int(self.state.fallbacks[0]), "adapted": False}
