"""The policy protocol every benchmark method implements, and the policies of the package.

A :class:`Policy` is driven by :func:`tldr_gym.evaluation.loop.rollout`, the one episode loop
of the package: ``reset(info)`` after the env's reset (the ``info`` of the reset: the oracle
reads the episode's true weights there), then per step ``act(obs)`` and ``observe(info)`` with
the ``info`` of that step (the transition an adaptive method learns from). ``diagnostics()``
reports what the harness records per episode.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # the controllers import Numba's kernels: only where a controller runs
    from tldr_gym.controllers.tracking import TrackingController


@runtime_checkable
class Policy(Protocol):
    """What the rollout loop asks of a policy."""

    def reset(self, info: Mapping[str, Any]) -> None:
        """Start an episode; ``info`` is the env's reset info."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The action (actuated joints' torques, N m) for observation ``obs``."""

    def observe(self, info: Mapping[str, Any]) -> None:
        """The ``info`` of the step just taken (its transition, ground truth for the oracle)."""

    def diagnostics(self) -> dict[str, Any]:
        """Per-episode counters: at least ``fallbacks`` (int) and ``adapted`` (bool)."""


class BasePolicy:
    """A policy that ignores ``reset``/``observe`` and reports no fallbacks: subclass and
    override :meth:`act` (and the others where needed)."""

    def reset(self, info: Mapping[str, Any]) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def observe(self, info: Mapping[str, Any]) -> None:
        pass

    def diagnostics(self) -> dict[str, Any]:
        return {"fallbacks": 0, "adapted": False}


def check_scorable(controller: Any, score_from: int | None) -> None:
    """Refuse ``score_from`` for a controller in realistic sensing (one episode's or a batch's)."""
    if score_from is not None and getattr(controller, "sensing", "ideal") != "ideal":
        raise ValueError(
            "score_from scores the model on the simulator's true transitions, which a controller in "
            "realistic sensing does not see; leave it None (the harness scores realistic sensing with "
            "tldr_gym.policies.measured.MeasuredPolicy)"
        )


def torque_error(sq_error: float, sq_torque: float) -> float | None:
    """The closed-loop torque error, ``sqrt(sum (pred - tau)^2 / sum tau^2)`` from the two sums
    (one episode's); None where it is undefined (no torque scored, or not finite)."""
    if not sq_torque > 0:
        return None
    with np.errstate(all="ignore"):
        ratio = np.float64(sq_error) / np.float64(sq_torque)
    return float(np.sqrt(ratio)) if np.isfinite(ratio) else None


class ControllerPolicy(BasePolicy):
    """A :class:`TrackingController` (computed torque, PFL or PD with an online model) as a policy.

    With ``score_from`` set, it also scores its model in closed loop: from that step on, the
    model's prediction of each visited transition's joint torques, made before the model learns
    from it, against the torques the simulator applied (``diagnostics()["torque_error"]``: the
    RMS of the difference over the RMS torque).
    """

    def __init__(self, controller: TrackingController, score_from: int | None = None):
        check_scorable(controller, score_from)
        self.controller = controller
        self.score_from = score_from
        self._reset_score()

    def _reset_score(self) -> None:
        self._step = 0
        self._sq_error = 0.0
        self._sq_torque = 0.0

    def reset(self, info: Mapping[str, Any]) -> None:
        self.controller.reset(info)
        self._reset_score()

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.controller.act_observation(obs)

    def observe(self, info: Mapping[str, Any]) -> None:
        scoring = self.score_from is not None and self._step >= self.score_from
        self._step += 1
        if not scoring:
            self.controller.observe(info)
            return
        # the prediction before the model learns from the step, with the features of that one
        # evaluation (the controller skips a diverged step, which is not scored either)
        pred = self.controller.observe(info, predict=True)
        if pred is not None:  # sums of one or two squares: Python floats, NumPy's arithmetic
            sq_error = sq_torque = 0.0
            for p, t in zip(pred.reshape(-1).tolist(), np.asarray(info["joint_torque"], dtype=np.float64).tolist()):
                d = p - t
                sq_error += d * d
                sq_torque += t * t
            self._sq_error += sq_error
            self._sq_torque += sq_torque

    def diagnostics(self) -> dict[str, Any]:
        model = self.controller.model
        out: dict[str, Any] = {
            "fallbacks": int(self.controller.fallbacks),
            "adapted": bool(model is not None and model.adapted),
        }
        if self.score_from is not None and model is not None:
            out["torque_error"] = torque_error(self._sq_error, self._sq_torque)
        return out


class RandomPolicy(BasePolicy):
    """Uniform random torques within the limits, seeded at each reset from the episode's seed."""

    def __init__(self, limits: np.ndarray, seed: int = 0):
        self.limits = np.asarray(limits, dtype=np.float64)
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)

    def reset(self, info: Mapping[str, Any]) -> None:
        self.rng = np.random.default_rng(self.seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.uniform(-self.limits, self.limits)


class PerturbedPolicy(BasePolicy):
    """``base`` plus an open-loop torque ``perturbation(t)`` (t = steps x dt), clipped to the limits.

    The clock restarts at each reset unless ``continuous_clock`` (then a restarted episode
    continues the same torque signal)."""

    def __init__(
        self,
        base: Policy | None,
        perturbation: Callable[[float], np.ndarray],
        limits: np.ndarray,
        dt: float,
        continuous_clock: bool = False,
    ):
        self.base = base
        self.perturbation = perturbation
        self.limits = np.asarray(limits, dtype=np.float64)
        self.dt = float(dt)
        self.continuous_clock = continuous_clock
        self.steps = 0

    def reset(self, info: Mapping[str, Any]) -> None:
        if not self.continuous_clock:
            self.steps = 0
        if self.base is not None:
            self.base.reset(info)

    def act(self, obs: np.ndarray) -> np.ndarray:
        u = self.perturbation(self.steps * self.dt)
        self.steps += 1
        if self.base is not None:
            return np.clip(self.base.act(obs) + u, -self.limits, self.limits)
        return u

    def observe(self, info: Mapping[str, Any]) -> None:
        if self.base is not None:
            self.base.observe(info)

    def diagnostics(self) -> dict[str, Any]:
        return self.base.diagnostics() if self.base is not None else super().diagnostics()
