"""The gradient learners' online models and the stable-baselines3 policies for a batch of episodes.

The batched counterparts, for :func:`~tldr_gym.evaluation.loop.rollout_batch`, of what MAML,
ANIL, CoDA, SAC and PPO run per episode:

- :class:`BatchedGradientModel`: :class:`~tldr_gym.controllers.adaptation.GradientModel` for
  ``n`` episodes. The adaptations due at a step (the first after ``shots`` finite transitions,
  then one every ``readapt_every`` on the latest ``window``) are one batched computation, the
  learner's ``adapt_batch`` (MAML and ANIL: the SGD steps ``vmap``-ed over the episodes; CoDA:
  the contexts' Adam steps over the batch), with the guard's fallbacks per episode; a candidate
  replaces an episode's model only if it fits that support set at least as well; the N
  episodes' networks predict in one NumPy pass over stacked weights.
- :class:`BatchedHistoryRLPolicy`: :class:`~tldr_gym.policies.rl.HistoryRLPolicy` (the
  SAC/PPO baselines with their history observation, residual or not) for ``n`` episodes: the
  histories and nominal torques batched, the network one episode's row at a time.
- :func:`batched_learned_policy`: the batched form of a per-episode policy of these methods
  (what :func:`~tldr_gym.policies.methods.batched_policy` asks for).

Episode ``i`` of a batch gives what it gives run alone: bit for bit in the adaptation on the
arm's and the acrobot's support sets, and to round-off where the batched products round
differently from the per-episode ones (the tests bound it).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from tldr_gym.controllers.adaptation import GradientModel
from tldr_gym.meta.gradient import NetworkBatch, NetworkPredictor
from tldr_gym.policies.batched import (
    BatchedControllerPolicy,
    BatchedModel,
    BatchedPolicy,
    BatchedTrackingController,
)
from tldr_gym.policies.policy import ControllerPolicy

__all__ = ["BatchedGradientModel", "BatchedHistoryRLPolicy", "batched_learned_policy"]


def _check_count(name: str, value: Any) -> int:
    if not (isinstance(value, (int, np.integer)) and value >= 1):
        raise ValueError(f"{name} = {value!r} is invalid; valid range is integers >= 1")
    return int(value)


class BatchedGradientModel(BatchedModel):
    """:class:`~tldr_gym.controllers.adaptation.GradientModel` for ``n`` episodes at once.

    Parameters
    ----------
    learner
        A learner with ``prior()`` (a :class:`~tldr_gym.meta.gradient.NetworkPredictor`)
        and ``adapt_batch(xs (B, K, d), ys (B, K, m))`` (a
        :class:`~tldr_gym.meta.gradient.BatchedAdaptation`): MAML, ANIL, CoDA.
    n
        Episodes in the batch.
    shots, readapt_every, window
        As :class:`~tldr_gym.controllers.adaptation.GradientModel`'s.

    Per episode the same steps: finite transitions are recorded (the latest
    ``max(window, shots)`` kept); the ``shots``-th adapts, and after it every
    ``readapt_every``-th on the latest ``window``; a candidate is kept if its support MSE is at
    most the current model's (else counted in ``n_rejected``). Episodes due at one step adapt
    in one ``adapt_batch`` call, grouped by the size of their support set (an episode that
    skipped a non-finite transition falls out of step with the others and adapts at its own
    step). :attr:`messages` holds each episode's adaptation warnings, which are also raised
    unless ``raise_warnings`` is False (a harness that counts them per episode from
    :attr:`messages`).
    """

    def __init__(
        self,
        learner: Any,
        n: int,
        shots: int,
        readapt_every: int | None = None,
        window: int | None = None,
        raise_warnings: bool = True,
    ):
        if not callable(getattr(learner, "adapt_batch", None)):
            raise ValueError(f"{type(learner).__name__} has no adapt_batch; valid learners are MAML, ANIL, CoDA")
        self.n = _check_count("n", n)
        self.shots = _check_count("shots", shots)
        self.readapt_every = None if readapt_every is None else _check_count("readapt_every", readapt_every)
        self.window = self.shots if window is None else _check_count("window", window)
        self.learner = learner
        self.raise_warnings = raise_warnings
        prior = learner.prior()
        if not isinstance(prior, NetworkPredictor):
            raise ValueError(f"{type(learner).__name__}.prior() must be a NetworkPredictor, got {type(prior).__name__}")
        self._prior = NetworkBatch.tile(prior, self.n)
        self._capacity = max(self.window, self.shots)
        self.reset({})

    @classmethod
    def from_model(cls, model: GradientModel, n: int) -> BatchedGradientModel | None:
        """The batched form of a per-episode model built by
        :func:`~tldr_gym.controllers.learned.gradient_model` (its ``adapt`` a learner's bound
        ``adapt``, the learner with ``adapt_batch``); None for any other adaptation function."""
        learner = getattr(model._adapt, "__self__", None)
        if learner is None or getattr(model._adapt, "__name__", None) != "adapt":
            return None
        if not callable(getattr(learner, "adapt_batch", None)):
            return None
        return cls(learner, n, model.shots, model.readapt_every, model.window)

    @property
    def adapted(self) -> np.ndarray:
        return self._adapted.copy()

    def reset(self, infos: Mapping[str, Any]) -> None:
        self.current = self._prior.take(np.arange(self.n))  # a writable copy of the prior per episode
        self._xs: np.ndarray | None = None  # (n, capacity, d) ring buffers, allocated at the first transition
        self._ys: np.ndarray | None = None
        self._seen = np.zeros(self.n, dtype=np.int64)
        self._adapted = np.zeros(self.n, dtype=bool)
        self.n_updates = np.zeros(self.n, dtype=np.int64)
        self.n_rejected = np.zeros(self.n, dtype=np.int64)
        self.messages: list[list[str]] = [[] for _ in range(self.n)]

    def predict(self, x: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return self.current.predict(np.asarray(x, dtype=np.float64), rows)

    def observe(self, x: np.ndarray, y: np.ndarray, mask: np.ndarray, infos: Mapping[str, Any]) -> None:
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        valid = mask & np.isfinite(x).all(axis=1) & np.isfinite(y).all(axis=1)
        idx = np.flatnonzero(valid)
        if not idx.size:
            return
        if self._xs is None or self._ys is None:
            self._xs = np.zeros((self.n, self._capacity, x.shape[1]))
            self._ys = np.zeros((self.n, self._capacity, y.shape[1]))
        slot = self._seen[idx] % self._capacity
        self._xs[idx, slot] = x[idx]
        self._ys[idx, slot] = y[idx]
        self._seen[idx] += 1
        seen = self._seen[idx]
        due = seen == self.shots
        if self.readapt_every is not None:
            due |= self._adapted[idx] & ((seen - self.shots) % self.readapt_every == 0)
        if due.any():
            self._adapt(idx[due])

    def _adapt(self, due: np.ndarray) -> None:
        assert self._xs is not None and self._ys is not None
        wanted = np.where(self._adapted[due], self.window, self.shots)
        sizes = np.minimum(wanted, np.minimum(self._seen[due], self._capacity))
        for size in np.unique(sizes):  # one group unless the episodes fell out of step
            group = due[sizes == size]
            slots = (self._seen[group][:, None] - size + np.arange(size)) % self._capacity
            xs, ys = self._xs[group[:, None], slots], self._ys[group[:, None], slots]
            with warnings.catch_warnings():
                if not self.raise_warnings:
                    warnings.simplefilter("ignore", RuntimeWarning)
                result = self.learner.adapt_batch(xs, ys)
            for i, messages in zip(group, result.messages):
                self.messages[i].extend(messages)
            # as GradientModel: keep a candidate only if it fits the support set at least as well
            accept = result.network.support_mse(xs, ys) <= self.current.take(group).support_mse(xs, ys)
            self.current.put(group[accept], result.network.take(np.flatnonzero(accept)))
            self.n_updates[group[accept]] += 1
            self.n_rejected[group[~accept]] += 1
            self._adapted[group] = True


def batched_learned_policy(policy: Any, n: int) -> BatchedPolicy | None:
    """The batched form, for ``n`` episodes, of a per-episode policy of a gradient learner (a
    :class:`~tldr_gym.policies.policy.ControllerPolicy` whose model is a
    :class:`~tldr_gym.controllers.adaptation.GradientModel` of MAML, ANIL or CoDA) or of an
    :class:`~tldr_gym.policies.rl.HistoryRLPolicy` (the RL baselines); None for any other policy."""
    from tldr_gym.policies.rl import HistoryRLPolicy

    if type(policy) is HistoryRLPolicy:
        return BatchedHistoryRLPolicy(policy.model, policy.interface, policy.env, n)
    if isinstance(policy, ControllerPolicy) and isinstance(policy.controller.model, GradientModel):
        model = BatchedGradientModel.from_model(policy.controller.model, n)
        if model is not None:
            return BatchedControllerPolicy(BatchedTrackingController(policy.controller, model, n), policy.score_from)
    return None


class BatchedHistoryRLPolicy:
    """:class:`~tldr_gym.policies.rl.HistoryRLPolicy` for ``n`` episodes: the histories
    and the nominal torques of the batch as one
    :class:`~tldr_gym.policies.rl.RLInterfaceState`; the actions of every row in one
    :class:`~tldr_gym.policies.rl_actor.NumpyActor` call, each bit for bit what its episode gets
    alone."""

    def __init__(self, model: Any, interface: Any, env: Any, n: int):
        from tldr_gym.policies.rl import RLInterfaceState
        from tldr_gym.policies.rl_actor import NumpyActor

        self.model = model
        self.actor = NumpyActor(model)
        self.interface = interface
        self.n = _check_count("n", n)
        self.state = RLInterfaceState(interface, env, self.n)
        self._last: np.ndarray | None = None

    def reset(self, infos: Mapping[str, Any]) -> None:
        self._last = None
        self.state.fallbacks = np.zeros(self.n, dtype=np.int64)

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape != (self.n, self.state.env_obs_dim):
            raise ValueError(
                f"observations must have shape {(self.n, self.state.env_obs_dim)} (one row per sub-env), "
                f"got {obs.shape}"
            )
        self._last = self.state.act(self.actor, obs, self._last)
        return self._last.copy()

    def observe(self, infos: Mapping[str, Any]) -> None:
        pass

    def diagnostics(self) -> list[dict[str, Any]]:
        return [{"fallbacks": int(f), "adapted": False} for f in self.state.fallbacks]
