"""Online models: what the controller's inverse-dynamics model is at each step of an episode.

Every :class:`OnlineModel` starts from a prior predictor, records transitions ``(x_t, y_t)``
(the env's ``info["model_input"]`` and ``info["joint_torque"]``) and, after ``shots``
transitions, adapts:

- :class:`FixedModel`: never adapts (nominal, or an unadapted learner's prior).
- :class:`TrueModel`: the oracle; follows the env's true weights (a mid-episode payload too).
- :class:`LinearRLSModel`: ``y = V(x) w`` with fixed features (TLDR's learned ``V(x; theta)`` or
  the true regressor ``V*``). After ``shots`` transitions the weights are the regularised least
  squares fit (the prior as a Gaussian with covariance ``P0``), then every transition updates
  them by recursive least squares with forgetting factor ``lambda``:

  .. math::
     S = \\lambda I + V P V^T,\\quad K = P V^T S^{-1},\\quad
     w \\leftarrow w + K (y - V w),\\quad P \\leftarrow (P - K V P) / \\lambda

  with ``P`` bounded by the prior covariance's trace (no wind-up when the excitation fades),
  and reset to the prior covariance when a transition's normalised innovation
  ``(y - V w)^T S^-1 (y - V w) / noise_var`` exceeds ``reset_factor`` times its running mean
  (covariance resetting: an abrupt parameter change, such as a payload, is re-learned at once
  instead of at the pace of the forgetting factor).
- :class:`GradientModel`: a learner whose ``adapt`` takes gradient steps (MAML, ANIL, CoDA);
  adapts on the first ``shots`` transitions and, optionally, again every ``readapt_every``
  transitions on the latest ``window``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from tldr_gym.controllers.models import FeatureMap, LinearPredictor
from tldr_gym.meta.base import Predictor


def _check_shots(shots: int) -> int:
    if not (isinstance(shots, (int, np.integer)) and shots >= 1):
        raise ValueError(f"shots = {shots!r} is invalid; valid range is integers >= 1")
    return int(shots)


class OnlineModel(ABC):
    """The controller's current model and how it learns from transitions."""

    shots: int = 0
    """transitions recorded before the first adaptation (0: never adapts)"""

    @property
    @abstractmethod
    def predictor(self) -> Predictor:
        """The model to use for the next control step."""

    def reset(self, info: Mapping[str, Any] | None = None) -> None:
        """Forget the episode: back to the prior (``info``: the env's reset info)."""

    def observe(self, x: np.ndarray, y: np.ndarray, info: Mapping[str, Any] | None = None) -> None:
        """Record one transition: input ``x`` (d,) and the torques ``y`` (m,) it took."""

    @property
    def adapted(self) -> bool:
        return False


class FixedModel(OnlineModel):
    """A model that never changes."""

    def __init__(self, predictor: Predictor):
        self._predictor = predictor

    @property
    def predictor(self) -> Predictor:
        return self._predictor


class TrueModel(OnlineModel):
    """The true features with the env's current true weights (``info["true_weights"]``)."""

    def __init__(self, features: FeatureMap, weights: np.ndarray):
        self._initial = np.array(weights, dtype=np.float64)
        self._model = LinearPredictor(features, self._initial)

    @property
    def predictor(self) -> Predictor:
        return self._model

    def reset(self, info: Mapping[str, Any] | None = None) -> None:
        """The episode's true weights from the reset ``info`` (the initial ones without it)."""
        if info is not None and "true_weights" in info:
            self._model.weights = np.array(info["true_weights"], dtype=np.float64)
        else:
            self._model.weights = self._initial.copy()

    def observe(self, x, y, info=None) -> None:
        if info is not None and "true_weights" in info:
            self._model.weights = np.array(info["true_weights"], dtype=np.float64)


class LinearRLSModel(OnlineModel):
    """Least squares after ``shots`` transitions, then recursive least squares with forgetting.

    Parameters
    ----------
    features
        ``V``: (N, d) -> (N, m, r).
    prior_weights
        ``w0`` (r,): the weights before adaptation (TLDR: the mean training weights; the
        regressor baseline: the nominal weights).
    prior_covariance
        ``P0`` (r, r): the prior's covariance, in units of the torque noise variance
        ``noise_var`` (N^2 m^2); the least-squares fit is the posterior mean.
    shots
        Transitions before the first fit (K).
    forgetting
        RLS forgetting factor ``lambda`` in (0, 1]; 1 keeps every transition.
    noise_var
        Variance of the torque residual assumed by the fit (N^2 m^2).
    reset_factor
        Reset the covariance to the prior when the normalised innovation exceeds this many
        times its running mean (None: never).
    bias
        An optional fixed term ``b(x)`` ((N, d) -> (N, m)) added to ``V(x) w``; the fits see
        ``y - b(x)``.
    """

    def __init__(
        self,
        features: FeatureMap,
        prior_weights: np.ndarray,
        prior_covariance: np.ndarray | None,
        shots: int,
        forgetting: float = 0.995,
        noise_var: float = 1e-4,
        reset_factor: float | None = 100.0,
        bias: Callable[[np.ndarray], np.ndarray] | None = None,
    ):
        w0 = np.array(prior_weights, dtype=np.float64).reshape(-1)
        r = w0.shape[0]
        if prior_covariance is None:
            prior_covariance = np.diag(np.maximum(w0**2, 1e-2))
        p0 = np.array(prior_covariance, dtype=np.float64)
        if p0.shape != (r, r) or not np.all(np.isfinite(p0)):
            raise ValueError(f"prior_covariance must be a finite ({r}, {r}) matrix, got shape {p0.shape}")
        if not (0 < forgetting <= 1):
            raise ValueError(f"forgetting = {forgetting!r} is invalid; valid range is (0, 1]")
        if not (np.isfinite(noise_var) and noise_var > 0):
            raise ValueError(f"noise_var = {noise_var!r} is invalid; valid range is (0, inf)")
        self.features = features
        self.shots = _check_shots(shots)
        self.forgetting = float(forgetting)
        self.noise_var = float(noise_var)
        if reset_factor is not None and not (np.isfinite(reset_factor) and reset_factor > 1):
            raise ValueError(f"reset_factor = {reset_factor!r} is invalid; valid range is (1, inf) or None")
        self.reset_factor = reset_factor
        self.prior_weights = w0
        # symmetrise and floor the prior so its precision exists
        p0 = 0.5 * (p0 + p0.T) + 1e-9 * np.eye(r) * max(np.trace(p0) / r, 1e-12)
        self._p_prior = p0 / self.noise_var  # normalised: in units of noise_var
        self._precision_prior = np.linalg.inv(self._p_prior)
        self._max_trace = float(np.trace(self._p_prior))
        self.bias = bias
        self._model = LinearPredictor(features, w0, bias)
        self.reset()

    @property
    def predictor(self) -> LinearPredictor:
        return self._model

    @property
    def adapted(self) -> bool:
        return self._adapted

    @property
    def covariance(self) -> np.ndarray:
        """The current weight covariance (N^-2 m^-2 scaled back to ``noise_var`` units)."""
        return self._p * self.noise_var

    def reset(self, info: Mapping[str, Any] | None = None) -> None:
        self._model.weights = self.prior_weights.copy()
        self._p = self._p_prior.copy()
        self._xs: list[np.ndarray] = []
        self._ys: list[np.ndarray] = []
        self._adapted = False
        self.n_updates = 0
        self.n_resets = 0
        self._nis_mean: float | None = None
        self._since_reset = 0

    def observe(self, x, y, info=None) -> None:
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            return
        if self.bias is not None:
            y = y - np.asarray(self.bias(x[None]), dtype=np.float64).reshape(y.shape)
        if not self._adapted:
            self._xs.append(x)
            self._ys.append(y)
            if len(self._xs) >= self.shots:
                self._fit(np.stack(self._xs), np.stack(self._ys))
            return
        self._rls(x, y)

    def _fit(self, xs: np.ndarray, ys: np.ndarray) -> None:
        v = self.features(xs)  # (K, m, r)
        a = v.reshape(-1, v.shape[-1])
        b = ys.reshape(-1)
        precision = self._precision_prior + a.T @ a
        rhs = self._precision_prior @ self.prior_weights + a.T @ b
        try:
            w = np.linalg.solve(precision, rhs)
            p = np.linalg.inv(precision)
        except np.linalg.LinAlgError:
            return
        if np.all(np.isfinite(w)):
            self._model.weights = w
            self._p = 0.5 * (p + p.T)
            self._adapted = True
            self.n_updates += 1

    def _rls(self, x: np.ndarray, y: np.ndarray) -> None:
        v = self.features(x[None])[0]  # (m, r)
        innovation = y - v @ self._model.weights
        p = self._p
        pv = p @ v.T
        s = self.forgetting * np.eye(v.shape[0]) + v @ pv
        nis = float(innovation @ np.linalg.solve(s, innovation)) / self.noise_var
        self._since_reset += 1
        if self.reset_factor is not None and np.isfinite(nis):
            if (
                self._nis_mean is not None
                and self._since_reset > self.shots
                and nis > self.reset_factor * max(self._nis_mean, float(v.shape[0]))
            ):
                p = self._p_prior.copy()
                pv = p @ v.T
                s = self.forgetting * np.eye(v.shape[0]) + v @ pv
                self.n_resets += 1
                self._since_reset = 0
            else:
                self._nis_mean = nis if self._nis_mean is None else 0.98 * self._nis_mean + 0.02 * nis
        k = np.linalg.solve(s, pv.T).T
        w = self._model.weights + k @ innovation
        p = (p - k @ pv.T) / self.forgetting
        p = 0.5 * (p + p.T)
        tr = np.trace(p)
        if tr > self._max_trace:
            p *= self._max_trace / tr
        if np.all(np.isfinite(w)) and np.all(np.isfinite(p)):
            self._model.weights = w
            self._p = p
            self.n_updates += 1


def _support_mse(model: Predictor, x: np.ndarray, y: np.ndarray) -> float:
    err = np.asarray(model.predict(x), dtype=np.float64) - y
    mse = float(np.mean(err**2))
    return mse if math.isfinite(mse) else math.inf


class GradientModel(OnlineModel):
    """A learner adapted by its own ``adapt(x, y)`` (gradient steps for MAML, ANIL and CoDA).

    Parameters
    ----------
    prior
        The predictor before adaptation (``learner.prior()``).
    adapt
        ``(x (K, d), y (K, m)) -> Predictor``.
    shots
        Transitions before the first adaptation.
    readapt_every
        Adapt again every this many transitions on the latest ``window`` (None: adapt once).
    window
        How many of the latest transitions a re-adaptation uses (default: ``shots``).

    An adaptation that fits its support set worse than the model it would replace (a diverged
    gradient descent) is rejected and counted in ``n_rejected``.
    """

    def __init__(
        self,
        prior: Predictor,
        adapt: Callable[[np.ndarray, np.ndarray], Predictor],
        shots: int,
        readapt_every: int | None = None,
        window: int | None = None,
    ):
        self.shots = _check_shots(shots)
        if readapt_every is not None:
            _check_shots(readapt_every)
        self.readapt_every = readapt_every
        self.window = _check_shots(window) if window is not None else self.shots
        self._prior = prior
        self._adapt = adapt
        self.reset()

    @property
    def predictor(self) -> Predictor:
        return self._current

    @property
    def adapted(self) -> bool:
        return self._adapted

    def reset(self, info: Mapping[str, Any] | None = None) -> None:
        self._current = self._prior
        self._buffer: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=max(self.window, self.shots))
        self._seen = 0
        self._adapted = False
        self.n_updates = 0
        self.n_rejected = 0

    def observe(self, x, y, info=None) -> None:
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            return
        self._buffer.append((x, y))
        self._seen += 1
        due = self._seen == self.shots or (
            self._adapted and self.readapt_every is not None and (self._seen - self.shots) % self.readapt_every == 0
        )
        if due:
            data = list(self._buffer)[-(self.shots if not self._adapted else self.window) :]
            xs = np.stack([d[0] for d in data])
            ys = np.stack([d[1] for d in data])
            candidate = self._adapt(xs, ys)
            # gradient steps can diverge on an ill-conditioned support set: keep a step only
            # if it fits the support set at least as well as the model it replaces
            if _support_mse(candidate, xs, ys) <= _support_mse(self._current, xs, ys):
                self._current = candidate
                self.n_updates += 1
            else:
                self.n_rejected += 1
            self._adapted = True
