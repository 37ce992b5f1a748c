"""Policies in realistic sensing: they see only what a robot measures.

:class:`MeasuredPolicy` (one episode) and :class:`MeasuredBatchedPolicy` (a batch in lockstep)
wrap a benchmark policy. They hand it the observation (measured angles and velocities) and, from
each step's ``info``, only :func:`~tldr_gym.envs.sensing.measured_info` (time, reference,
divergence, measurements, commanded torque). An adaptive controller learns from the transitions a
:class:`~tldr_gym.controllers.estimation.TransitionEstimator` rebuilds from those measurements
(``window // 2`` steps late), and it estimates them itself, as a user's controller does: the
policy's :class:`~tldr_gym.controllers.tracking.TrackingController` (or batched one) senses
realistically (:func:`~tldr_gym.controllers.baselines.make_controller` builds it so for the env;
one built otherwise is switched with ``measure``). A policy with no such controller gets the
estimates handed over in its ``info`` (``model_input`` and ``joint_torque``), from the same
estimator code. A method that needs the ground truth by definition (the oracle: the true model)
still gets the episode's parameters and true weights, never the true state or transitions.

Scoring stays on the ground truth: the torque error of the policy's model
(``diagnostics()["torque_error"]``) compares its prediction of each true transition with the
torques that really acted, before the model learns from anything of that step.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from tldr_gym.controllers.adaptation import TrueModel
from tldr_gym.controllers.estimation import TransitionEstimator, estimator_for
from tldr_gym.envs.sensing import measured_info

#: what a ground-truth method (the oracle) may read besides the measurements: the true model
#: (its friction coefficients too, in an env with friction)
MODEL_KEYS = TrueModel.reads

#: the estimator for an env (:func:`tldr_gym.controllers.estimation.estimator_for`)
transition_estimator = estimator_for


def _controllers(policy: Any) -> list[Any]:
    """The tracking controllers (per-episode or batched) that drive ``policy``: its own, or one
    per episode of a :class:`~tldr_gym.policies.batched.PerEpisodePolicies`; [] if any
    policy has none."""
    controller = getattr(policy, "controller", None)
    if controller is not None and hasattr(controller, "measure"):
        return [controller]
    policies = getattr(policy, "policies", None)
    if not policies:
        return []
    found = [_controllers(getattr(p, "policy", p)) for p in policies]
    return [c[0] for c in found] if all(len(c) == 1 for c in found) else []


def _self_estimating(policy: Any, estimator: TransitionEstimator, ground_truth: bool) -> bool:
    """Make the controllers of ``policy`` sense realistically (each with its own estimator, set
    as ``estimator``); True if it has them (it estimates its transitions itself)."""
    controllers = _controllers(policy)
    for controller in controllers:
        if controller.estimator is None:
            controller.measure(estimator.fresh())
        if ground_truth:
            controller.allowed_truth = tuple(dict.fromkeys((*controller.allowed_truth, *MODEL_KEYS)))
    return bool(controllers)


def _policy_info(info: Mapping[str, Any], ground_truth: bool) -> dict[str, Any]:
    out = measured_info(info)
    if ground_truth:
        for key in MODEL_KEYS:
            for name in (key, f"_{key}"):
                if name in info:
                    out[name] = info[name]
    return out


def _measured_state(info: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    if "measured_q" not in info or "measured_qd" not in info:
        raise ValueError(
            "realistic sensing needs the env's measurements (info['measured_q'], info['measured_qd']): "
            "make the env with sensing='realistic'"
        )
    return np.asarray(info["measured_q"], dtype=np.float64), np.asarray(info["measured_qd"], dtype=np.float64)


class _Score:
    """The closed-loop torque error of a model on the true transitions (see the module docstring)."""

    def __init__(self, n: int, score_from: int | None):
        self.score_from = score_from
        self.step = 0
        self.sq_error = np.zeros(n)
        self.sq_torque = np.zeros(n)

    def add(self, predict: Any, info: Mapping[str, Any], rows: np.ndarray) -> None:
        if self.score_from is not None and predict is not None and self.step >= self.score_from and rows.size:
            y = np.asarray(info["joint_torque"], dtype=np.float64).reshape(len(self.sq_error), -1)[rows]
            x = np.asarray(info["model_input"], dtype=np.float64).reshape(len(self.sq_error), -1)[rows]
            with np.errstate(all="ignore"):
                pred = np.asarray(predict(x, rows), dtype=np.float64).reshape(y.shape)
                self.sq_error[rows] += np.sum((pred - y) ** 2, axis=1)
            self.sq_torque[rows] += np.sum(y**2, axis=1)
        self.step += 1

    def value(self, i: int) -> float | None:
        if self.sq_torque[i] <= 0:
            return None
        ratio = self.sq_error[i] / self.sq_torque[i]
        return float(math.sqrt(ratio)) if math.isfinite(ratio) else None


class MeasuredPolicy:
    """A per-episode :class:`~tldr_gym.policies.policy.Policy` in realistic sensing.

    ``policy``: the method's policy, built without its own score (``score_model=False``);
    ``score_from``: the first step scored (None: no torque error, e.g. no model)."""

    def __init__(
        self, policy: Any, estimator: TransitionEstimator, ground_truth: bool = False, score_from: int | None = None
    ):
        self.policy = policy
        self.estimator = estimator
        self.ground_truth = ground_truth
        self._inject = not _self_estimating(policy, estimator, ground_truth)
        """hand the estimated transitions over (a policy with no controller of its own)"""
        self._score_from = score_from
        self._score = _Score(1, score_from)
        self._predict = self._find_predict()

    def _find_predict(self) -> Any:
        """``predict(x, rows)`` of the policy's model (None without one): looked up once, the
        model's current predictor read at each call."""
        model = getattr(getattr(self.policy, "controller", None), "model", None)
        if model is None:
            return None
        return lambda x, rows: model.predictor.predict(x)

    def reset(self, info: Mapping[str, Any]) -> None:
        _measured_state(info)
        if self._inject:
            self.estimator.reset_from(info)
        self._score = _Score(1, self._score_from)
        self.policy.reset(_policy_info(info, self.ground_truth))

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.policy.act(obs)

    def observe(self, info: Mapping[str, Any]) -> None:
        diverged = bool(info.get("diverged", False))
        rows = np.zeros(0, dtype=np.int64) if diverged else np.zeros(1, dtype=np.int64)
        self._score.add(self._predict, info, rows)
        seen = _policy_info(info, self.ground_truth)
        if self._inject:
            transition = self.estimator.observe_info(seen)
            if transition is not None and not diverged:
                seen["model_input"], seen["joint_torque"] = transition
        self.policy.observe(seen)

    def diagnostics(self) -> dict[str, Any]:
        out = dict(self.policy.diagnostics())
        out.pop("torque_error", None)
        if self._score_from is not None and self._predict is not None:
            out["torque_error"] = self._score.value(0)
        return out


class MeasuredBatchedPolicy:
    """:class:`MeasuredPolicy` for a :class:`~tldr_gym.policies.batched.BatchedPolicy`: one
    estimator over the batch (lockstep: every episode's transitions come at the same steps)."""

    def __init__(
        self, policy: Any, estimator: TransitionEstimator, ground_truth: bool = False, score_from: int | None = None
    ):
        self.policy = policy
        self.n = int(policy.n)
        self.estimator = estimator
        self.ground_truth = ground_truth
        self._inject = not _self_estimating(policy, estimator, ground_truth)
        self._score_from = score_from
        self._score = _Score(self.n, score_from)
        self._predict = self._find_predict()

    def _find_predict(self) -> Any:
        """``predict(x, rows)`` of the policy's model (None without one): looked up once, the
        model's current predictor read at each call."""
        model = getattr(getattr(self.policy, "controller", None), "model", None)
        if model is not None:  # a batched model: row b of x with episode rows[b]'s model
            return model.predict
        policies = getattr(self.policy, "policies", None)
        if policies is None:
            return None
        models = [getattr(getattr(p, "policy", p), "controller", None) for p in policies]
        models = [getattr(c, "model", None) for c in models]
        if any(m is None for m in models):
            return None

        def predict(x: np.ndarray, rows: np.ndarray) -> np.ndarray:
            return np.stack([np.asarray(models[r].predictor.predict(xi)).reshape(-1) for xi, r in zip(x, rows)])

        return predict

    def reset(self, infos: Mapping[str, Any]) -> None:
        _measured_state(infos)
        if self._inject:
            self.estimator.reset_from(infos)
        self._score = _Score(self.n, self._score_from)
        self.policy.reset(_policy_info(infos, self.ground_truth))

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.policy.act(obs)

    def observe(self, infos: Mapping[str, Any]) -> None:
        diverged = np.asarray(infos.get("diverged", np.zeros(self.n, dtype=bool)), dtype=bool).reshape(self.n)
        self._score.add(self._predict, infos, np.flatnonzero(~diverged))
        seen = _policy_info(infos, self.ground_truth)
        if self._inject:
            transition = self.estimator.observe_info(seen)
            if transition is not None:
                seen["model_input"], seen["joint_torque"] = transition
                seen["_model_input"] = seen["_joint_torque"] = ~diverged
        self.policy.observe(seen)

    def diagnostics(self) -> list[dict[str, Any]]:
        out = [dict(d) for d in self.policy.diagnostics()]
        scored = self._score_from is not None and self._predict is not None
        for i, d in enumerate(out):
            d.pop("torque_error", None)
            if scored:
                d["torque_error"] = self._score.value(i)
        return out
