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
import warnings
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from tldr_gym.controllers.filtering import RegressionFilter
from tldr_gym.controllers.models import FeatureMap, LinearPredictor
from tldr_gym.controllers.rls import RLSState
from tldr_gym.meta.interface import Predictor
from tldr_gym.physics.friction import FRICTION_VELOCITY


def _features_of(features: FeatureMap, x: np.ndarray) -> np.ndarray:
    """``features`` at a batch (N, d) or at one point (d,), the point passed as a batch of one: a
    closed-form regressor evaluated on NumPy scalars rounds its powers differently (by an ulp)
    than on arrays, and batches of episodes evaluate it on arrays."""
    return features(x) if x.ndim > 1 else features(x[None])[0]


_FIRST = np.zeros(1, dtype=np.int64)  # the rows of a batch of one
_DATA = np.ones(1, dtype=bool)  # its mask: the transition is fed


_EVIDENCE_GRID = 10.0 ** np.linspace(-12.0, 2.0, 281)  # noise variances over the residuals' mean square


def evidence_noise_var(a: np.ndarray, b: np.ndarray, prior_weights: np.ndarray, prior_cov: np.ndarray) -> np.ndarray:
    """The torque-noise variance that maximises the evidence of each of a batch of regressions.

    ``b = a w + e`` with ``w ~ N(prior_weights, prior_cov)`` and ``e ~ N(0, s I)``: rows ``a``
    (B, N, r), targets ``b`` (B, N); returns ``s`` (B,), the maximiser of the marginal likelihood
    ``N(b; a w0, a P0 a^T + s I)`` (empirical Bayes) on a grid of 20 points per decade from
    ``1e-12`` to ``100`` times the mean square of the prior's residual ``b - a w0`` (so within 6%).
    With the eigenvalues ``g`` of ``a P0 a^T`` and the residual ``c`` in its eigenbasis the
    log-evidence is ``-1/2 sum log(g + s) - 1/2 sum c^2 / (g + s)``."""
    residual = b - a @ prior_weights
    g, u = np.linalg.eigh(a @ prior_cov @ np.swapaxes(a, -1, -2))
    c2 = (np.swapaxes(u, -1, -2) @ residual[..., None])[..., 0] ** 2
    scale = np.mean(residual**2, axis=-1) + 1e-300
    s = scale[:, None] * _EVIDENCE_GRID  # (B, G)
    total = np.maximum(g, 0.0)[:, None, :] + s[:, :, None]  # (B, G, N)
    log_evidence = -0.5 * (np.log(total) + c2[:, None, :] / total).sum(axis=-1)
    return s[np.arange(len(s)), np.argmax(log_evidence, axis=1)]


RESIDUAL_WEIGHT = 0.02
"""the weight of the newest squared innovation in a filtering model's running residual variance
(:attr:`LinearRLSModel.predictive_std`): about the last 50 rows"""


def track_residuals(residual_var: np.ndarray, interval: np.ndarray, rows: np.ndarray, innovation: np.ndarray) -> None:
    """One step of the running residual variance behind ``predictive_std``, for the episodes
    ``rows`` (B,) with a-priori innovations ``innovation`` (B, m): ``residual_var`` (n, m), NaN until
    an episode's first finite innovation, and ``interval`` (n, 2), the innovations inside ``+-2``
    std as it stood before them and the innovations checked, change in place. An innovation that
    is not finite is skipped."""
    e2 = innovation * innovation
    rv = residual_var[rows]
    finite = np.isfinite(innovation).all(axis=1)
    checked = finite & ~np.isnan(rv).any(axis=1)
    interval[rows[checked], 0] += np.sum(e2[checked] <= 4.0 * rv[checked], axis=1)
    interval[rows[checked], 1] += e2.shape[1]
    new = np.where(np.isnan(rv), e2, (1.0 - RESIDUAL_WEIGHT) * rv + RESIDUAL_WEIGHT * e2)
    residual_var[rows[finite]] = new[finite]


FIT_FAILED = (
    "the least-squares fit on {rows} transitions is not finite (transitions too large or degenerate); the "
    "model stays at its prior and tries again with each further transition (warned once per episode)"
)


def gains_of(theta: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Actuator gains ``1 + C theta`` ((..., n)) from the estimated deviations ``theta`` (..., n - 1),
    clipped to [0.5, 2] (a gain that far off is no estimate)."""
    return np.clip(1.0 + theta @ basis.T, 0.5, 2.0)


def _check_shots(shots: int) -> int:
    if not (isinstance(shots, (int, np.integer)) and shots >= 1):
        raise ValueError(f"shots = {shots!r} is invalid; valid range is integers >= 1")
    return int(shots)


class OnlineModel(ABC):
    """The controller's current model and how it learns from transitions."""

    shots: int = 0
    """transitions recorded before the first adaptation (0: never adapts)"""
    reads: tuple[str, ...] = ()
    """the simulator's ground-truth ``info`` entries the model reads by definition (the oracle's
    true model); a controller in realistic sensing refuses any other"""

    @property
    @abstractmethod
    def predictor(self) -> Predictor:
        """The model to use for the next control step."""

    def reset(self, info: Mapping[str, Any] | None = None) -> None:
        """Forget the episode: back to the prior (``info``: the env's reset info)."""

    def observe(self, x: np.ndarray, y: np.ndarray, info: Mapping[str, Any] | None = None) -> None:
        """Record one transition: input ``x`` (d,) and the torques ``y`` (m,) it took."""

    def predict_unchecked(self, x: np.ndarray) -> np.ndarray:
        """The current model's torques at finite float64 inputs that the caller built (the
        controller): (N, m) for ``x`` (N, d), (m,) for one point (d,). The control loop's call: a
        model may skip re-checking ``x`` and take one point as a vector (cheaper in NumPy)."""
        if x.ndim == 1:
            return np.asarray(self.predictor.predict(x[None]), dtype=np.float64).reshape(-1)
        return np.asarray(self.predictor.predict(x), dtype=np.float64)

    def predict_and_observe(self, x: np.ndarray, y: np.ndarray, info: Mapping[str, Any] | None = None) -> np.ndarray:
        """The current model's prediction (m,) of the torques ``y`` at ``x`` (d,), made before it
        learns from them, then :meth:`observe` of the transition: one call, so that a model can
        evaluate its features of ``x`` once for both (the closed-loop score)."""
        x = np.asarray(x, dtype=np.float64)
        with np.errstate(all="ignore"):
            pred = np.asarray(self.predictor.predict(x[None]), dtype=np.float64).reshape(-1)
        self.observe(x, y, info)
        return pred

    @property
    def adapted(self) -> bool:
        return False

    @property
    def actuator_gains(self) -> np.ndarray | None:
        """The actuators' gains the model believes in ((n_actuated,): the torque that acts per unit
        commanded), by which the controller divides the torques it wants; None: 1."""
        return None


class FixedModel(OnlineModel):
    """A model that never changes."""

    def __init__(self, predictor: Predictor):
        self._predictor = predictor

    @property
    def predictor(self) -> Predictor:
        return self._predictor


def true_weights_of(info: Mapping[str, Any], friction: bool = False) -> np.ndarray:
    """The true weights an ``info`` reports (single or batched), followed by the episode's Coulomb
    coefficients (``info["friction"]``) when ``friction``: the weights of :func:`with_friction`'s
    features."""
    w = np.asarray(info["true_weights"], dtype=np.float64)
    return np.concatenate([w, np.asarray(info["friction"], dtype=np.float64)], axis=-1) if friction else w


def with_friction(features: FeatureMap, n_dof: int) -> FeatureMap:
    """``features`` and, per joint, the column of the smooth Coulomb law: ``tanh(q'_j / v_s)`` in
    row ``j`` (:func:`~tldr_gym.physics.friction.friction_torque`); with the coefficients as their
    weights, the actuator torques of an env with friction (``joint_torque = V* w* - friction_torque``)."""
    eye = np.eye(n_dof)

    def columns(x: np.ndarray) -> np.ndarray:
        v = features(x)
        qd = np.asarray(x, dtype=np.float64)[..., 2 * n_dof : 3 * n_dof]
        return np.concatenate([v, np.tanh(qd / FRICTION_VELOCITY)[..., None, :] * eye], axis=-1)

    return columns


class TrueModel(OnlineModel):
    """The true features with the env's current true weights (``info["true_weights"]``); with
    ``friction``, the features :func:`with_friction` and the weights :func:`true_weights_of`
    (the true model of an env with Coulomb friction)."""

    reads = ("params", "true_weights", "friction", "actuator_gain")

    def __init__(self, features: FeatureMap, weights: np.ndarray, friction: bool = False):
        self.friction = friction
        self._gains: np.ndarray | None = None
        self._features = features
        self._initial = np.array(weights, dtype=np.float64)
        self._model = LinearPredictor(features, self._initial)

    @property
    def predictor(self) -> Predictor:
        return self._model

    def reset(self, info: Mapping[str, Any] | None = None) -> None:
        """The episode's true weights from the reset ``info`` (the initial ones without it)."""
        if info is not None and "true_weights" in info:
            self._model.weights = true_weights_of(info, self.friction)
        else:
            self._model.weights = self._initial.copy()
        # the oracle knows what the simulator knows about the robot, its actuators included
        gains = None if info is None else info.get("actuator_gain")
        self._gains = None if gains is None else np.array(gains, dtype=np.float64).reshape(-1)

    @property
    def actuator_gains(self) -> np.ndarray | None:
        return self._gains

    def observe(self, x, y, info=None) -> None:
        if info is not None and "true_weights" in info:
            self._model.weights = true_weights_of(info, self.friction)

    def predict_unchecked(self, x: np.ndarray) -> np.ndarray:
        return _features_of(self._features, x) @ self._model.weights

    def predict_and_observe(self, x, y, info=None) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        with np.errstate(all="ignore"):
            pred = self.predict_unchecked(x)
        self.observe(x, y, info)
        return pred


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
    columns
        Optionally ``V`` and ``b`` in one call: ``[V(x) | b(x)]``, (N, d) -> (N, m, r (+ 1 with
        ``bias``)) and (d,) -> (m, r (+ 1)) (a learner's
        :meth:`~tldr_gym.meta.base.TaskLinearLearner.columns`: one forward pass of its network per
        transition instead of two). It must equal ``features`` and ``bias``; it is called on
        finite inputs only. Without it, the model calls ``features`` and ``bias`` on one point
        (d,) as well as on batches.
    estimate_noise
        Estimate the episode's torque-noise variance from its own data at the first fit (the
        evidence maximiser, :func:`evidence_noise_var`), ``noise_var`` then being its floor; the
        prior covariance, the posterior and the reset test follow it. False: ``noise_var`` is
        the variance (ideal sensing, where the transitions are exact).
    actuated, gain_std
        Estimate the actuators' gains with the weights: the joints ``actuated`` (at least two; the
        commanded torques' rows) and the prior std ``gain_std`` of each gain around 1. The torque
        that acts is ``g * u`` for the commanded ``u``, so the rows become ``[V(x) | -diag(u) C]
        [w; theta] = u`` with ``g = 1 + C theta`` (linear in both: one fit, one RLS), and
        :attr:`actuator_gains` tells the controller to command ``tau / g``. A common scale of ``w``
        and ``g`` fits the same data, so only the gains' ratios are estimated: ``C`` (n, n - 1) is
        an orthonormal basis of the deviations with zero mean, and the weights absorb the common
        scale (as with one actuator, which has no gain to estimate). None: the gains are 1 (ideal
        sensing: ``y`` is the torque that acted).
    row_filter
        Learn from filtered rows (:class:`~tldr_gym.controllers.filtering.RegressionFilter`):
        both sides of ``y - b(x) = V(x) w`` pass through the same low-pass filter before the fit
        and RLS (realistic sensing: the transitions' accelerations are raw differences of noisy
        velocities, which the filter averages out). None: the rows as they come.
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
        columns: FeatureMap | None = None,
        row_filter: RegressionFilter | None = None,
        estimate_noise: bool = False,
        actuated: Sequence[int] | None = None,
        gain_std: float | None = None,
    ):
        w0 = np.array(prior_weights, dtype=np.float64).reshape(-1)
        r = w0.shape[0]
        if prior_covariance is None:
            prior_covariance = np.diag(np.maximum(w0**2, 1e-2))
        p0 = np.array(prior_covariance, dtype=np.float64)
        if p0.shape != (r, r) or not np.all(np.isfinite(p0)):
            raise ValueError(f"prior_covariance must be a finite ({r}, {r}) matrix, got shape {p0.shape}")
        self.rank = r
        self.prior_weights = w0
        self.actuated: np.ndarray | None = None
        self.gain_basis: np.ndarray | None = None
        if gain_std is not None:
            if not (isinstance(gain_std, (int, float)) and 0 < gain_std < 1):
                raise ValueError(f"gain_std = {gain_std!r} is invalid; valid range is (0, 1) (a fraction)")
            if actuated is None or len(actuated) < 2:
                raise ValueError(
                    f"estimating actuator gains needs the actuated joints (actuated), at least two, got {actuated!r}: "
                    "with one actuator a common scale of the weights and the gain fits the same data"
                )
            self.actuated = np.asarray(actuated, dtype=np.int64)
            g = len(self.actuated) - 1
            # an orthonormal basis of the zero-mean deviations (the columns of Q after the first)
            q, _ = np.linalg.qr(np.column_stack([np.ones(g + 1), np.eye(g + 1)[:, :g]]))
            self.gain_basis = q[:, 1:]
            w0 = np.concatenate([w0, np.zeros(g)])  # the gains' deviations from 1, in that basis
            p0 = np.block([[p0, np.zeros((r, g))], [np.zeros((g, r)), gain_std**2 * np.eye(g)]])
            r += g
        self.gain_std = gain_std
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
        self._w0 = w0  # the state's prior: the weights, then any gains' deviations
        # symmetrise and floor the prior so its precision exists
        p0 = 0.5 * (p0 + p0.T) + 1e-9 * np.eye(r) * max(np.trace(p0) / r, 1e-12)
        self._p_prior = p0 / self.noise_var  # normalised: in units of noise_var
        self._precision_prior = np.linalg.inv(self._p_prior)
        self._max_trace = float(np.trace(self._p_prior))
        self.bias = bias
        self.columns = columns
        self.row_filter = row_filter
        self.estimate_noise = bool(estimate_noise)
        self._model = LinearPredictor(features, self.prior_weights, bias)
        self.reset()

    @property
    def predictor(self) -> LinearPredictor:
        return self._model

    @property
    def adapted(self) -> bool:
        return self._adapted

    @property
    def actuator_gains(self) -> np.ndarray | None:
        if self.gain_basis is None:
            return None
        return gains_of(self._state.w[0, self.rank :], self.gain_basis)

    def augment(self, v: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The rows ``[V(x) | -diag(u)]`` (..., m, r + n_actuated) of features ``v`` (..., m, r) and
        commanded torques ``y`` (..., m) when the model estimates gains; else ``v``."""
        if self.actuated is None:
            return v
        u = np.zeros((*v.shape[:-1], len(self.actuated)))
        for j, joint in enumerate(self.actuated):
            u[..., joint, j] = -y[..., joint]
        return np.concatenate([v, u @ self.gain_basis], axis=-1)

    @property
    def covariance(self) -> np.ndarray:
        """The current weight covariance (N^-2 m^-2 scaled back to ``noise_var`` units; with
        gains, theirs after the weights')."""
        return self._p * self.episode_noise_var

    @property
    def episode_noise_var(self) -> float:
        """The torque-noise variance the model assumes now (N^2 m^2): ``noise_var``, or with
        ``estimate_noise`` the episode's estimate once it has fitted."""
        return float(self._state.noise_var[0])

    def rls_state(self, n: int) -> RLSState:
        """A fresh :class:`~tldr_gym.controllers.rls.RLSState` of ``n`` episodes at this model's prior."""
        return RLSState(
            self._w0,
            self._p_prior,
            n,
            self.forgetting,
            self.noise_var,
            self.reset_factor,
            self.shots,
            self._max_trace,
        )

    @property
    def _p(self) -> np.ndarray:
        """The weight covariance in units of ``noise_var`` (r, r)."""
        return self._state.p[0]

    @property
    def n_updates(self) -> int:
        """Fits and RLS steps taken this episode."""
        return int(self._state.n_updates[0])

    @property
    def n_resets(self) -> int:
        """Covariance resets this episode."""
        return int(self._state.n_resets[0])

    def reset(self, info: Mapping[str, Any] | None = None) -> None:
        self._model.weights = self.prior_weights.copy()
        self._state = self.rls_state(1)
        self._handed_over = 0  # the state's n_updates when the predictor last took its weights
        self._xs: list[np.ndarray] = []  # the rows collected for the first fit: inputs, or filtered V(x)
        self._ys: list[np.ndarray] = []
        self._adapted = False
        self._fit_warned = False
        self._residual_var: np.ndarray | None = None  # (1, m): track_residuals' state, from the first RLS row
        self._interval = np.zeros((1, 2), dtype=np.int64)
        if self.row_filter is not None:
            self.row_filter.reset(1)

    # -- one point: the control loop's calls -------------------------------------------------
    def _features_and_bias(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """``V(x)`` (..., m, r) and ``b(x)`` (..., m) (None without a bias) at finite inputs
        ``x`` (..., d): one point (d,) or a batch (N, d)."""
        if self.columns is not None:
            cols = self.columns(x)
            if self.bias is None:
                return cols, None
            r = self.rank
            return cols[..., :r], cols[..., r]
        v = _features_of(self.features, x)
        if self.bias is None:
            return v, None
        return v, np.asarray(self.bias(x if x.ndim > 1 else x[None]), dtype=np.float64).reshape(v.shape[:-1])

    def predict_unchecked(self, x: np.ndarray) -> np.ndarray:
        v, b = self._features_and_bias(x)
        y = v @ self._model.weights
        return y if b is None else y + b

    def predict_and_observe(self, x, y, info=None) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        # the control loop's step: one kernel call, as a batch's, which checks that the transition
        # is data (columns take any input; a feature map may refuse one that is not finite)
        one_point = self._adapted and x.ndim == 1 and y.ndim == 1 and self.row_filter is None and self.actuated is None
        if not (one_point and self.columns is not None) and not all(
            map(math.isfinite, x.ravel().tolist() + y.ravel().tolist())
        ):
            return np.full(y.shape, math.nan)  # no prediction of a transition that is not data
        if one_point:
            with np.errstate(all="ignore"):
                v, b = self._features_and_bias(x)
                pred = self._state.predict_and_step(v[None], y[None], x[None], _DATA, None if b is None else b[None])
            self._hand_over_weights()
            return pred[0]
        with np.errstate(all="ignore"):
            v, b = self._features_and_bias(x)
            linear = v @ self._model.weights
            pred = linear if b is None else linear + b
        if self.actuated is not None:  # the rows carry the commanded torques too
            v, linear = self.augment(v, y), None
        self._learn(x, y if b is None else y - b, v, linear)
        return pred

    def observe(self, x, y, info=None) -> None:
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if not all(map(math.isfinite, x.ravel().tolist() + y.ravel().tolist())):
            return
        if not self._adapted and self.bias is None and self.row_filter is None:
            self._learn(x, y, None, None)  # collecting: the fit evaluates the features of all shots at once
            return
        v, b = self._features_and_bias(x)
        self._learn(x, y if b is None else y - b, self.augment(v, y), None)

    def _learn(self, x: np.ndarray, y: np.ndarray, v: np.ndarray | None, linear: np.ndarray | None) -> None:
        """One finite transition: ``y`` without the bias, ``v = V(x)`` and ``linear = V(x) w``
        when already computed (None: not yet)."""
        if self.row_filter is not None:
            if v is None:
                v = self.augment(_features_of(self.features, x), y)
            phi, z = self.row_filter.step(None, v[None], y[None])
            self._learn_row(phi[0], z[0])
            return
        if not self._adapted:
            self._xs.append(x)
            self._ys.append(y)
            if len(self._xs) >= self.shots:
                self._fit(np.stack(self._xs), np.stack(self._ys))
            return
        if v is None:
            v = self.augment(_features_of(self.features, x), y)
        self._rls(v, y - (v @ self._state.w[0] if linear is None else linear))

    def _learn_row(self, v: np.ndarray, y: np.ndarray) -> None:
        """One filtered row: ``F[V(x)]`` (m, r) and ``F[y - b(x)]`` (m,)."""
        if not self._adapted:
            self._xs.append(v)
            self._ys.append(y)
            if len(self._xs) >= self.shots:
                self._fit_rows(np.stack(self._xs), np.stack(self._ys))
            return
        self._rls(v, y - v @ self._state.w[0])

    def _fit(self, xs: np.ndarray, ys: np.ndarray) -> None:
        self._fit_rows(self.augment(self.features(xs), ys), ys)

    def _fit_rows(self, v: np.ndarray, ys: np.ndarray) -> None:
        """The regularised least-squares fit on rows ``V`` (K, m, r) and bias-free torques (K, m)."""
        a = v.reshape(-1, v.shape[-1])
        b = ys.reshape(-1)
        scale = 1.0  # the prior precision's factor: an estimated noise variance's (x 1.0 is exact)
        if self.estimate_noise:
            scale = self.noise_prior_scale(a[None], b[None])[0]
            self._state.set_noise(0, self.noise_var / scale, self._p_prior / scale)
        precision = self._precision_prior * scale + a.T @ a
        rhs = (self._precision_prior @ self._w0) * scale + a.T @ b
        try:
            with np.errstate(all="ignore"):
                w = np.linalg.solve(precision, rhs)
                p = np.linalg.inv(precision)
        except np.linalg.LinAlgError:
            w = p = np.full(1, np.nan)
        if np.all(np.isfinite(w)) and np.all(np.isfinite(p)):
            self._model.weights = w[: self.rank]
            self._state.fitted(0, w, p)
            self._adapted = True
        elif not self._fit_warned:
            self._fit_warned = True
            warnings.warn(FIT_FAILED.format(rows=len(ys)), RuntimeWarning, stacklevel=2)

    def noise_prior_scale(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Per regression of a batch (rows ``a`` (B, N, r), targets ``b`` (B, N)): the factor
        ``noise_var / s`` of the evidence's noise variance ``s`` (floored at ``noise_var``), by
        which the prior precision in noise units is multiplied."""
        s = np.full(len(a), self.noise_var)  # where the evidence cannot be evaluated: the floor
        try:
            with np.errstate(all="ignore"):
                found = evidence_noise_var(a, b, self._w0, self._p_prior * self.noise_var)
            s = np.where(np.isfinite(found), found, s)
        except np.linalg.LinAlgError:  # rows so large that their Gram matrix overflows
            pass
        return self.noise_var / np.maximum(s, self.noise_var)

    @property
    def predictive_std(self) -> np.ndarray | None:
        """A filtering model's (realistic sensing's) predictive std per output (m,): the root of a
        running mean (weight :data:`RESIDUAL_WEIGHT`) of the squared a-priori innovations of the
        rows it learned from by RLS, so that ``prediction +- 2 std`` is an empirical 95% interval
        of its rows (measured 96-97% in ``benchmarks/calibration.py``). None before the first RLS
        row, and for a model without a filter."""
        rv = self._residual_var
        return None if rv is None or np.isnan(rv[0]).any() else np.sqrt(rv[0])

    @property
    def interval_coverage(self) -> float | None:
        """The share of this episode's a-priori innovations that fell inside ``+-2`` :attr:`predictive_std`
        as it stood before each (the calibration of the interval); None before any was checked."""
        inside, checked = self._interval[0]
        return float(inside / checked) if checked else None

    def _rls(self, v: np.ndarray, innovation: np.ndarray) -> None:
        """One RLS step on ``V(x)`` (m, r) and the innovation ``y - b(x) - V(x) w`` (m,): the
        batch of one of :meth:`RLSState.step`."""
        if self.row_filter is not None:
            if self._residual_var is None:
                self._residual_var = np.full((1, innovation.shape[0]), np.nan)
            track_residuals(self._residual_var, self._interval, _FIRST, innovation[None])
        self._state.step(_FIRST, v[None], innovation[None])
        self._hand_over_weights()

    def _hand_over_weights(self) -> None:
        """After a kernel step, the predictor takes the state's weights if they changed: as a new
        array, so that a caller's earlier weights stay as they were."""
        updates = self._state.n_updates[0]
        if updates != self._handed_over:
            self._handed_over = updates
            self._model.assign_weights(self._state.w[0, : self.rank].copy())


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
