"""Many episodes in lockstep: batched controllers, online models and policies.

The batched counterparts of :class:`~tldr_gym.controllers.tracking.TrackingController`, the online
models of :mod:`tldr_gym.controllers.adaptation`, :class:`~tldr_gym.policies.policy.Policy` and
:func:`~tldr_gym.evaluation.loop.rollout`, for a
:class:`~tldr_gym.envs.vector.TrackingVectorEnv` of ``N`` sub-envs. Each does the per-episode
maths operation by operation over the batch (NumPy, no Python loop over episodes), so episode
``i`` of a batch gives what the same episode run alone gives, up to round-off (the tests hold
the tracking errors to 1e-9 rad):

- :class:`BatchedTrackingController`: computed torque, collocated PFL (the Newton iterations over
  the batch with per-episode convergence masks) and PD, with the PD fallback per episode;
- :class:`BatchedTrueModel` (oracle), :class:`BatchedFixedModel` (nominal) and
  :class:`BatchedLinearRLS` (the true regressor, TLDR): least squares after K shots as batched
  solves, then RLS with forgetting, trace bound and covariance resetting under per-episode masks;
- :class:`BatchedControllerPolicy`, and :class:`PerEpisodePolicies`, the fallback for the
  methods with no batched form (random, a user's own): one per-episode policy per sub-env, in a loop.

:func:`tldr_gym.policies.methods.batched_policy` builds the batched policy of a method;
:func:`tldr_gym.evaluation.loop.rollout_batch` runs it.

MAML, ANIL and CoDA (their adaptation vectorised over the episodes) and SAC and PPO (the batch
in one ``predict``) are batched in :mod:`tldr_gym.policies.batched_learned`.

"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from tldr_gym.controllers.adaptation import (
    FIT_FAILED,
    FixedModel,
    LinearRLSModel,
    OnlineModel,
    TrueModel,
    gains_of,
    track_residuals,
    true_weights_of,
)
from tldr_gym.controllers.estimation import TransitionEstimator, check_measured
from tldr_gym.controllers.law_kernels import accumulate_score, commands, kernel_gains, limited, model_inputs
from tldr_gym.controllers.tracking import TrackingController
from tldr_gym.meta.interface import Predictor
from tldr_gym.policies.policy import Policy, check_scorable, torque_error

__all__ = [
    "BatchedControllerPolicy",
    "BatchedFixedModel",
    "BatchedLinearRLS",
    "BatchedModel",
    "BatchedPolicy",
    "BatchedTrackingController",
    "BatchedTrueModel",
    "PerEpisodePolicies",
    "batched_model",
]


def _mT(a: np.ndarray) -> np.ndarray:
    return a.swapaxes(-1, -2)


def _row_mask(infos: Mapping[str, Any], key: str, n: int) -> np.ndarray:
    """The sub-envs that report ``key`` in a batched ``info`` (all of them without a ``_key`` mask)."""
    mask = infos.get(f"_{key}")
    return np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)


# -- online models -----------------------------------------------------------------------------
class BatchedModel:
    """An online inverse-dynamics model per episode of a batch of ``n`` episodes.

    ``predict(x, rows)`` evaluates row ``b`` of ``x`` (B, d) with the model of episode ``rows[b]``;
    ``observe(x, y, mask, infos)`` records the transitions ``x`` (n, d), ``y`` (n, m) of the
    episodes in ``mask`` (n,)."""

    n: int

    def reset(self, infos: Mapping[str, Any]) -> None:
        """Every episode back to its prior (``infos``: the vector env's reset info)."""

    def predict(self, x: np.ndarray, rows: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def observe(self, x: np.ndarray, y: np.ndarray, mask: np.ndarray, infos: Mapping[str, Any]) -> None:
        pass

    def predict_and_observe(
        self, x: np.ndarray, y: np.ndarray, mask: np.ndarray, infos: Mapping[str, Any]
    ) -> np.ndarray:
        """Each episode's prediction (n, m) of ``y`` at ``x`` (n, d) by its model before it learns
        (NaN outside ``mask``), then :meth:`observe`: one call, so that a model can evaluate its
        features once for both (the closed-loop score)."""
        x = np.asarray(x, dtype=np.float64)
        pred = np.full(np.shape(y), np.nan)
        idx = np.flatnonzero(mask)
        if idx.size:
            with np.errstate(all="ignore"):
                pred[idx] = np.asarray(self.predict(x[idx], idx), dtype=np.float64).reshape(idx.size, -1)
        self.observe(x, y, mask, infos)
        return pred

    @property
    def adapted(self) -> np.ndarray:
        """(n,) bool: whether each episode's model has adapted."""
        return np.zeros(self.n, dtype=bool)

    @property
    def actuator_gains(self) -> np.ndarray | None:
        """(n, n_actuated): the actuator gains each episode's model believes in (None: 1)."""
        return None


def _linear(features: Callable[[np.ndarray], np.ndarray], weights: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``V(x) w`` row by row: features (B, m, r) of ``x`` (B, d), weights (B, r) -> (B, m)."""
    return (features(x) @ weights[:, :, None])[:, :, 0]


def _all_rows(rows: np.ndarray, n: int) -> bool:
    """Whether ``rows`` is every episode in order (the common call: no gather needed)."""
    return rows.shape[0] == n and (n == 0 or (int(rows[0]) == 0 and int(rows[-1]) == n - 1))


class BatchedFixedModel(BatchedModel):
    """One fixed predictor for every episode (:class:`~tldr_gym.controllers.adaptation.FixedModel`)."""

    def __init__(self, predictor: Predictor, n: int):
        self.predictor = predictor
        self.n = n

    def predict(self, x: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return np.asarray(self.predictor.predict(x), dtype=np.float64)


class BatchedTrueModel(BatchedModel):
    """The oracle: the true features with each episode's current ``info["true_weights"]`` (with
    ``friction``, and its Coulomb coefficients: :class:`~tldr_gym.controllers.adaptation.TrueModel`)."""

    def __init__(
        self, features: Callable[[np.ndarray], np.ndarray], weights: np.ndarray, n: int, friction: bool = False
    ):
        self.features = features
        self.n = n
        self.friction = friction
        self._initial = np.array(weights, dtype=np.float64).reshape(-1)
        self.weights = np.tile(self._initial, (n, 1))
        self._gains: np.ndarray | None = None

    def reset(self, infos: Mapping[str, Any]) -> None:
        if "true_weights" in infos:
            self.weights = true_weights_of(infos, self.friction).reshape(self.n, -1).copy()
        else:
            self.weights = np.tile(self._initial, (self.n, 1))
        gains = infos.get("actuator_gain")  # the oracle knows the actuators too
        self._gains = None if gains is None else np.array(gains, dtype=np.float64).reshape(self.n, -1)

    @property
    def actuator_gains(self) -> np.ndarray | None:
        return self._gains

    def predict(self, x: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return _linear(self.features, self.weights if _all_rows(rows, self.n) else self.weights[rows], x)

    def observe(self, x: np.ndarray, y: np.ndarray, mask: np.ndarray, infos: Mapping[str, Any]) -> None:
        if "true_weights" in infos:
            weights = true_weights_of(infos, self.friction)
            if mask.all():
                self.weights[...] = weights
            else:
                self.weights[mask] = weights[mask]


class BatchedLinearRLS(BatchedModel):
    """:class:`~tldr_gym.controllers.adaptation.LinearRLSModel` for ``n`` episodes at once.

    The same maths per episode: the regularised least-squares fit once an episode has ``shots``
    finite transitions (batched ``np.linalg.solve`` over the episodes due), then RLS with
    forgetting, the trace bound and covariance resetting on the normalised-innovation test, in
    the per-episode model's compiled kernel (:mod:`tldr_gym.controllers.rls`: an episode's RLS
    steps are the same operations alone and in a batch). Built from a per-episode model, so both
    share one prior; its ``columns`` (a learner's features and bias in one pass) serve the control
    loop's calls."""

    def __init__(self, model: LinearRLSModel, n: int):
        self.n = n
        self.features = model.features
        self.bias = model.bias
        self.columns = model.columns
        # V(x) (B, m, r) and b(x) (B, m) at finite inputs (B, d): the per-episode model's own
        # evaluation (one pass through ``columns`` when it has them) serves the batch as it is
        self._features_and_bias = model._features_and_bias
        self.shots = model.shots
        self.noise_var = model.noise_var
        self._noise_prior_scale = model.noise_prior_scale if model.estimate_noise else None
        self._p_prior = model._p_prior
        self.prior_weights = model.prior_weights.copy()
        self.rank = model.rank
        self.actuated = model.actuated
        self._gain_basis = model.gain_basis
        self._augment = model.augment  # [V(x) | -diag(u)] when the model estimates gains
        self._precision_prior = model._precision_prior.copy()
        self._prior_rhs = self._precision_prior @ model._w0
        self._new_state = model.rls_state
        self.row_filter = None if model.row_filter is None else model.row_filter.fresh()
        self.reset({})

    @property
    def adapted(self) -> np.ndarray:
        return self._adapted.copy()

    @property
    def covariance(self) -> np.ndarray:
        """(n, r, r): each episode's weight covariance (``noise_var`` units scaled back)."""
        return self._state.p * self._state.noise_var[:, None, None]

    @property
    def episode_noise_var(self) -> np.ndarray:
        """(n,): the torque-noise variance each episode's model assumes now."""
        return self._state.noise_var.copy()

    @property
    def weights(self) -> np.ndarray:
        """(n, r): each episode's current weights (a view)."""
        return self._state.w if self.actuated is None else self._state.w[:, : self.rank]

    @property
    def actuator_gains(self) -> np.ndarray | None:
        """(n, n_actuated): each episode's estimated actuator gains (None: 1)."""
        if self._gain_basis is None:
            return None
        return gains_of(self._state.w[:, self.rank :], self._gain_basis)

    @property
    def n_updates(self) -> np.ndarray:
        """(n,): each episode's fits and RLS steps."""
        return self._state.n_updates

    @property
    def n_resets(self) -> np.ndarray:
        """(n,): each episode's covariance resets."""
        return self._state.n_resets

    def reset(self, infos: Mapping[str, Any]) -> None:
        n = self.n
        self._state = self._new_state(n)
        self._all = np.arange(n)
        self._xs: np.ndarray | None = None  # (n, capacity, d), allocated at the first transition
        self._ys: np.ndarray | None = None
        self._count = np.zeros(n, dtype=np.int64)
        self._adapted = np.zeros(n, dtype=bool)
        self._all_adapted = False
        self._fit_warned = np.zeros(n, dtype=bool)
        self._residual_var: np.ndarray | None = None  # (n, m), NaN until an episode's first RLS row
        self._interval = np.zeros((n, 2), dtype=np.int64)  # per episode: inside +-2 std, checked
        if self.row_filter is not None:
            self.row_filter.reset(n)

    def predict(self, x: np.ndarray, rows: np.ndarray) -> np.ndarray:
        v, b = self._features_and_bias(np.asarray(x, dtype=np.float64))
        y = (v @ (self.weights if _all_rows(rows, self.n) else self.weights[rows])[:, :, None])[:, :, 0]
        return y if b is None else y + b

    def observe(self, x: np.ndarray, y: np.ndarray, mask: np.ndarray, infos: Mapping[str, Any]) -> None:
        x, y, rows = self._valid_rows(x, y, mask)
        if rows is not None and not rows.size:
            return
        xr, yr = (x, y) if rows is None else (x[rows], y[rows])
        idx = np.arange(self.n) if rows is None else rows
        if self.bias is None and self.row_filter is None and not self._adapted[idx].any():
            # collecting: the fit evaluates all shots at once
            self._learn(rows, xr, yr, None, None)
            return
        v, b = self._features_and_bias(xr)
        self._learn(rows, xr, yr if b is None else yr - b, self._augment(v, yr), None)

    def predict_and_observe(
        self, x: np.ndarray, y: np.ndarray, mask: np.ndarray, infos: Mapping[str, Any]
    ) -> np.ndarray:
        """:meth:`BatchedModel.predict_and_observe` with one evaluation of the features and the
        bias for both (rows outside ``mask`` or not finite: NaN)."""
        if self._all_adapted and self.row_filter is None and self.actuated is None:
            # the common step: every episode learns by RLS, in one kernel call
            x = np.asarray(x, dtype=np.float64)
            y = np.asarray(y, dtype=np.float64)
            with np.errstate(all="ignore"):  # a row that is not data is evaluated too, and then ignored
                v, b = self._features_and_bias(x)
                return self._state.predict_and_step(v, y, x, mask, b)
        x, y, rows = self._valid_rows(x, y, mask)
        pred = np.full(y.shape, np.nan)
        if rows is not None and not rows.size:
            return pred
        xr, yr = (x, y) if rows is None else (x[rows], y[rows])
        with np.errstate(all="ignore"):
            v, b = self._features_and_bias(xr)
            linear = (v @ (self.weights if rows is None else self.weights[rows])[:, :, None])[:, :, 0]
            pred_rows = linear if b is None else linear + b
        if rows is None:
            pred = pred_rows
        else:
            pred[rows] = pred_rows
        if self.actuated is not None:  # the rows carry the commanded torques too
            v, linear = self._augment(v, yr), None
        self._learn(rows, xr, yr if b is None else yr - b, v, linear)
        return pred

    @staticmethod
    def _valid_rows(x: Any, y: Any, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """``x``, ``y`` as float64 and the episodes with a finite transition in ``mask`` (None:
        every episode, the common step, which then needs no gather)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        valid = mask & np.isfinite(x).all(axis=1) & np.isfinite(y).all(axis=1)
        return x, y, (None if valid.all() else np.flatnonzero(valid))

    def _learn(
        self,
        rows: np.ndarray | None,
        x: np.ndarray,
        y: np.ndarray,
        v: np.ndarray | None,
        linear: np.ndarray | None,
    ) -> None:
        """The finite transitions of the episodes ``rows`` (None: all, in order): inputs ``x``,
        bias-free torques ``y``, and when already computed ``v = V(x)`` and ``linear = V(x) w``
        (None otherwise; ``v`` is needed once an episode has adapted)."""
        idx = self._all if rows is None else rows
        every = rows is None
        if self.row_filter is not None:  # learn from the filtered rows (F[V(x)], F[y])
            if v is None:
                v = self._augment(self._features_and_bias(x)[0], y)
            x, y = self.row_filter.step(rows, v, y)
            v, linear = x, None
        adapted = self._adapted[idx]  # before this step's fits: an episode fitted now updates from the next
        if not adapted.all():
            collect = idx[~adapted]
            self._record(collect, x[~adapted], y[~adapted])
            due = collect[self._count[collect] >= self.shots]
            if due.size:
                self._fit(due)
            if not adapted.any():
                return
            idx, y, every = idx[adapted], y[adapted], False
            v = None if v is None else v[adapted]
            linear = None if linear is None else linear[adapted]
        assert v is not None
        if linear is None:  # with the state's weights: the gains' deviations too, if any
            w = self._state.w
            linear = (v @ (w if every else w[idx])[:, :, None])[:, :, 0]
        innovation = y - linear
        if self.row_filter is not None:
            self._track_residuals(idx, innovation)
        self._state.step(idx, v, innovation)  # the per-episode model's compiled RLS step

    def _track_residuals(self, idx: np.ndarray, innovation: np.ndarray) -> None:
        """The per-episode model's running residual variance, for the episodes ``idx``."""
        if self._residual_var is None:
            self._residual_var = np.full((self.n, innovation.shape[1]), np.nan)
        track_residuals(self._residual_var, self._interval, idx, innovation)

    @property
    def predictive_std(self) -> np.ndarray | None:
        """(n, m): each episode's :attr:`~tldr_gym.controllers.adaptation.LinearRLSModel.predictive_std`
        (NaN before its first RLS row); None without a filter."""
        return None if self._residual_var is None else np.sqrt(self._residual_var)

    @property
    def interval_coverage(self) -> np.ndarray:
        """(n,): each episode's :attr:`~tldr_gym.controllers.adaptation.LinearRLSModel.interval_coverage`
        (NaN before any innovation was checked)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return self._interval[:, 0] / self._interval[:, 1]

    def _record(self, idx: np.ndarray, x: np.ndarray, y: np.ndarray) -> None:
        if self._xs is None or self._ys is None:
            self._xs = np.zeros((self.n, self.shots, *x.shape[1:]))  # inputs, or filtered V(x)
            self._ys = np.zeros((self.n, self.shots, y.shape[1]))
        cap = self._xs.shape[1]
        if int(self._count[idx].max()) >= cap:  # a failed fit keeps collecting, as the per-episode model does
            self._xs = np.concatenate([self._xs, np.zeros_like(self._xs)], axis=1)
            self._ys = np.concatenate([self._ys, np.zeros_like(self._ys)], axis=1)
        self._xs[idx, self._count[idx]] = x
        self._ys[idx, self._count[idx]] = y
        self._count[idx] += 1

    def _fit(self, due: np.ndarray) -> None:
        assert self._xs is not None and self._ys is not None
        for c in np.unique(self._count[due]):  # one group unless a fit failed earlier
            idx = due[self._count[due] == c]
            b_n, c = len(idx), int(c)
            if self.row_filter is None:
                v = self.features(self._xs[idx, :c].reshape(b_n * c, -1))  # (B c, m, r)
                v = self._augment(v, self._ys[idx, :c].reshape(b_n * c, -1))
            else:
                v = self._xs[idx, :c].reshape(b_n * c, *self._xs.shape[2:])
            a = v.reshape(b_n, c * v.shape[1], v.shape[2])
            b = self._ys[idx, :c].reshape(b_n, -1)
            scale = np.ones(b_n)  # each episode's prior precision factor (x 1.0 is exact)
            if self._noise_prior_scale is not None:  # the prior in the units of its estimated noise variance
                scale = self._noise_prior_scale(a, b)
                self._state.set_noise(idx, self.noise_var / scale, self._p_prior / scale[:, None, None])
            precision = self._precision_prior * scale[:, None, None] + _mT(a) @ a
            rhs = self._prior_rhs * scale[:, None] + (_mT(a) @ b[:, :, None])[:, :, 0]
            try:
                with np.errstate(all="ignore"):
                    w = np.linalg.solve(precision, rhs[:, :, None])[:, :, 0]
                    p = np.linalg.inv(precision)
                ok = np.isfinite(w).all(axis=1)
            except np.linalg.LinAlgError:  # one singular system fails the batch: solve them one by one
                w = np.zeros((b_n, rhs.shape[1]))
                p = np.zeros_like(precision)
                ok = np.zeros(b_n, dtype=bool)
                for j in range(b_n):
                    try:
                        w[j] = np.linalg.solve(precision[j], rhs[j])
                        p[j] = np.linalg.inv(precision[j])
                        ok[j] = bool(np.isfinite(w[j]).all())
                    except np.linalg.LinAlgError:
                        pass
            ok &= np.isfinite(p).all(axis=(1, 2))
            failed = idx[~ok & ~self._fit_warned[idx]]
            if failed.size:  # once per episode; counted for every episode of the batch, as the vectorised maths'
                self._fit_warned[failed] = True
                warnings.warn(FIT_FAILED.format(rows=c), RuntimeWarning, stacklevel=2)
            done = idx[ok]
            self._state.fitted(done, w[ok], p[ok])
            self._adapted[done] = True
            self._all_adapted = bool(self._adapted.all())


def batched_model(model: OnlineModel | None, n: int) -> BatchedModel | None:
    """The batched counterpart of a per-episode online model (None for None); ValueError for a model
    with no batched form (gradient learners run per episode: :class:`PerEpisodePolicies`)."""
    if model is None:
        return None
    if isinstance(model, TrueModel):
        predictor = model.predictor
        assert isinstance(predictor, Predictor)
        return BatchedTrueModel(predictor.features, model._initial, n, model.friction)  # type: ignore[attr-defined]
    if isinstance(model, FixedModel):
        return BatchedFixedModel(model.predictor, n)
    if isinstance(model, LinearRLSModel):
        return BatchedLinearRLS(model, n)
    raise ValueError(
        f"{type(model).__name__} has no batched form; valid models are TrueModel, FixedModel, LinearRLSModel"
    )


# -- the controller ----------------------------------------------------------------------------
class BatchedTrackingController:
    """:class:`~tldr_gym.controllers.tracking.TrackingController` over a batch of ``n`` episodes.

    Built from a per-episode controller (:meth:`from_controller`), whose law, gains, PD gains,
    limits, Newton steps and sample time it takes, so the two compute the same torques. ``act``
    maps observations (n, obs_dim) to torques (n, n_actions); :attr:`fallbacks` (n,) counts each
    episode's PD fallbacks (a model output that is not finite, or a PFL solve that failed). It
    senses as the per-episode controller does: in realistic sensing it estimates the batch's
    transitions from the measurements with a fresh copy of that controller's estimator."""

    def __init__(self, controller: TrackingController, model: BatchedModel | None, n: int):
        if (model is None) != (controller.model is None):
            raise ValueError("model must be None exactly when the per-episode controller has none")
        self.n = int(n)
        self.model = model
        self.law = controller.law
        self.n_dof = controller.n_dof
        self.actuated = list(controller.actuated)
        self.tracked = list(controller.tracked)
        self.limits = controller.limits.copy()
        self.kp, self.kd = controller.gains.kp, controller.gains.kd
        self.pd_kp, self.pd_kd = controller.pd_kp, controller.pd_kd
        self.newton_steps = controller.newton_steps
        self.sample_time = controller.sample_time
        self.obs_dim = 3 * self.n_dof + 3 * len(self.tracked)
        self._rows = np.arange(self.n)
        self._tracked = np.array(self.tracked, dtype=np.int64)
        self._gains = kernel_gains(self.kp, self.kd, self.pd_kp, self.pd_kd)
        self._actuates_all = self.actuated == list(range(self.n_dof))
        self.allowed_truth = controller.allowed_truth
        self.sensing = "ideal"
        self.estimator: TransitionEstimator | None = None
        if controller.estimator is not None:
            self.measure(controller.estimator.fresh())
        self.reset({})

    def measure(self, estimator: TransitionEstimator) -> None:
        """Switch to realistic sensing (:meth:`TrackingController.measure`): transitions estimated
        by ``estimator`` from the batch's measurements."""
        self.sensing = "realistic"
        self.estimator = estimator

    @classmethod
    def from_controller(cls, controller: TrackingController, n: int) -> BatchedTrackingController:
        return cls(controller, batched_model(controller.model, n), n)

    def reset(self, infos: Mapping[str, Any]) -> None:
        if self.estimator is not None:
            check_measured(infos, self.allowed_truth, "this batched controller (sensing='realistic')")
            self.estimator.reset_from(infos)
        if self.model is not None:
            self.model.reset(infos)
        self.fallbacks = np.zeros(self.n, dtype=np.int64)
        self._a1 = np.zeros(self.n)

    def observe(self, infos: Mapping[str, Any], predict: bool = False) -> np.ndarray | None:
        """Feed each episode's last transition to its model (a diverged step's is not data).

        With ``predict``, return each episode's prediction (n, m) of the step's joint torques
        made before its model learns from them (the closed-loop score; the model evaluates its
        features once for both; NaN for the episodes not fed), or None without a model.

        In realistic sensing ``infos`` is ``measured_info`` of the step's: the transitions fed are
        the estimator's (``window // 2`` steps back; None while its window fills)."""
        if self.estimator is not None:
            check_measured(infos, self.allowed_truth, "this batched controller (sensing='realistic')")
            if self.model is None:
                return None
            transition = self.estimator.observe_info(infos)
            if transition is None:
                return None
            x, y = transition
            diverged = np.asarray(infos.get("diverged", np.zeros(self.n, dtype=bool)), dtype=bool).reshape(self.n)
            mask = ~diverged
        else:
            if self.model is None or "model_input" not in infos:
                return None
            mask = _row_mask(infos, "model_input", self.n) & ~np.asarray(infos.get("diverged", False), dtype=bool)
            x, y = infos["model_input"], infos["joint_torque"]
        if predict:
            return self.model.predict_and_observe(x, y, mask, infos)
        self.model.observe(x, y, mask, infos)
        return None

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Torques (n, n_actions) for observations (n, obs_dim) ``(cos q, sin q, q', reference)``."""
        obs = np.ascontiguousarray(obs, dtype=np.float64)
        if obs.shape != (self.n, self.obs_dim):
            raise ValueError(f"observations must have shape (n, obs_dim) = {(self.n, self.obs_dim)}, got {obs.shape}")
        n = self.n_dof
        q = np.arctan2(obs[:, n : 2 * n], obs[:, :n])  # NumPy's arctan2 is not always math.atan2's
        pd, v, bad_row = commands(obs, q, self._tracked, 0.5 * self.sample_time, self._gains)
        if bad_row >= 0:
            raise ValueError(
                f"the observation of sub-env {bad_row} must be finite, got obs[{bad_row}] = {obs[bad_row].tolist()}"
            )
        if self.model is None:
            return limited(pd, pd, self.limits, self.fallbacks)
        qd = obs[:, 2 * n : 3 * n]
        tau = self._pfl(q, qd, v) if self.law == "pfl" else self._computed_torque(q, qd, v)
        gains = self.model.actuator_gains
        if gains is not None:  # command what makes the believed actuators produce tau
            tau = tau / gains
        return limited(tau, pd, self.limits, self.fallbacks)

    __call__ = act

    def _predict(self, x: np.ndarray, rows: np.ndarray) -> np.ndarray:
        assert self.model is not None
        with np.errstate(all="ignore"):
            return np.asarray(self.model.predict(x, rows), dtype=np.float64)

    def _computed_torque(self, q: np.ndarray, qd: np.ndarray, v: np.ndarray) -> np.ndarray:
        y = self._predict(model_inputs(q, qd, v), self._rows)
        if y.shape != (self.n, self.n_dof):
            raise ValueError(f"the model must predict {self.n_dof} joint torques per episode, got shape {y.shape}")
        return y if self._actuates_all else y[:, self.actuated]

    def _pfl(self, q: np.ndarray, qd: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Row 1 solved for the shoulder acceleration by Newton steps on a finite-difference slope,
        episode by episode as :meth:`TrackingController._pfl`, each until it converges or fails."""
        num = self.n
        head = np.concatenate([np.sin(q), np.cos(q), qd], axis=1)
        v2 = v[:, 0]

        def rows(idx: np.ndarray, a1s: np.ndarray) -> np.ndarray:
            x = np.empty((len(idx), 8))
            x[:, :6] = head[idx]
            x[:, 6] = a1s
            x[:, 7] = v2[idx]
            y = self._predict(x, idx)
            if y.shape != (len(idx), 2):
                raise ValueError(f"PFL needs a model of both rows (N, 2), got shape {y.shape}")
            return y

        h = np.ones(num)
        a = np.where(np.isfinite(self._a1), self._a1, 0.0)
        y = rows(np.concatenate([self._rows, self._rows]), np.concatenate([a, a + h]))
        f0, f1 = y[:num, 0].copy(), y[num:, 0].copy()
        fa = f0.copy()
        ya = np.full((num, 2), np.nan)
        ok = np.ones(num, dtype=bool)
        running = np.ones(num, dtype=bool)
        with np.errstate(all="ignore"):
            for _ in range(max(self.newton_steps, 1)):
                idx = np.flatnonzero(running)
                if not idx.size:
                    break
                slope = (f1[idx] - f0[idx]) / h[idx]
                good = np.isfinite(slope) & (np.abs(slope) > 1e-9) & np.isfinite(fa[idx])
                ok[idx[~good]] = running[idx[~good]] = False
                idx, slope = idx[good], slope[good]
                if not idx.size:
                    break
                a_new = a[idx] - fa[idx] / slope
                y_new = rows(idx, a_new)
                finite = np.isfinite(y_new).all(axis=1)
                ok[idx[~finite]] = running[idx[~finite]] = False
                idx, a_new, y_new = idx[finite], a_new[finite], y_new[finite]
                h[idx] = a_new - a[idx]
                f0[idx] = fa[idx]
                f1[idx] = y_new[:, 0]
                a[idx] = a_new
                fa[idx] = y_new[:, 0]
                ya[idx] = y_new
                running[idx[(np.abs(fa[idx]) <= 1e-8) | (np.abs(h[idx]) < 1e-12)]] = False
        self._a1[ok] = a[ok]
        tau = ya[:, 1:2].copy()
        tau[~ok] = np.nan  # a failed solve: the PD fallback
        return tau


# -- policies ----------------------------------------------------------------------------------
@runtime_checkable
class BatchedPolicy(Protocol):
    """What :func:`rollout_batch` asks of a policy: :class:`~tldr_gym.policies.policy.Policy` for
    a batch, with the vector env's batched ``info`` (sub-envs along axis 0)."""

    n: int

    def reset(self, infos: Mapping[str, Any]) -> None:
        """Start every episode; ``infos`` is the vector env's reset info."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions (n, n_actions) for observations (n, obs_dim)."""

    def observe(self, infos: Mapping[str, Any]) -> None:
        """The batched ``info`` of the step just taken."""

    def diagnostics(self) -> list[dict[str, Any]]:
        """Per episode, what :meth:`Policy.diagnostics` reports."""


class BatchedControllerPolicy:
    """:class:`~tldr_gym.policies.policy.ControllerPolicy` for a batch: a
    :class:`BatchedTrackingController`, and with ``score_from`` set the closed-loop torque error of
    each episode's model (``diagnostics()[i]["torque_error"]``)."""

    def __init__(self, controller: BatchedTrackingController, score_from: int | None = None):
        check_scorable(controller, score_from)
        self.controller = controller
        self.n = controller.n
        self.score_from = score_from
        self._reset_score()

    def _reset_score(self) -> None:
        self._step = 0
        self._sq_error = np.zeros(self.n)
        self._sq_torque = np.zeros(self.n)

    def reset(self, infos: Mapping[str, Any]) -> None:
        self.controller.reset(infos)
        self._reset_score()

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.controller.act(obs)

    def observe(self, infos: Mapping[str, Any]) -> None:
        scoring = self.score_from is not None and self.controller.model is not None and self._step >= self.score_from
        self._step += 1
        if not scoring:
            self.controller.observe(infos)
            return
        # the predictions before the models learn from the step, with the features of that one
        # evaluation; a diverged step is not scored (nor learnt from)
        pred = self.controller.observe(infos, predict=True)
        mask = _row_mask(infos, "joint_torque", self.n) & ~np.asarray(infos.get("diverged", False), dtype=bool)
        if pred is None:
            return
        y = np.ascontiguousarray(infos["joint_torque"], dtype=np.float64)
        accumulate_score(
            np.ascontiguousarray(pred, dtype=np.float64).reshape(y.shape), y, mask, self._sq_error, self._sq_torque
        )

    def diagnostics(self) -> list[dict[str, Any]]:
        model = self.controller.model
        adapted = model.adapted if model is not None else np.zeros(self.n, dtype=bool)
        out: list[dict[str, Any]] = []
        for i in range(self.n):
            d: dict[str, Any] = {"fallbacks": int(self.controller.fallbacks[i]), "adapted": bool(adapted[i])}
            if self.score_from is not None and model is not None:
                d["torque_error"] = torque_error(self._sq_error[i], self._sq_torque[i])
            out.append(d)
        return out


def _row(infos: Mapping[str, Any], i: int) -> dict[str, Any]:
    """Sub-env ``i``'s ``info`` from a batched one (the keys it reports)."""
    out: dict[str, Any] = {}
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        mask = infos.get(f"_{key}")
        if mask is None or mask[i]:
            out[key] = value[i]
    return out


class PerEpisodePolicies:
    """The per-episode fallback: one :class:`~tldr_gym.policies.policy.Policy` per sub-env,
    driven in a Python loop: the random policy (a seeded generator per episode) and any method with
    no batched form (a user's own)."""

    def __init__(self, policies: Sequence[Policy]):
        self.policies = list(policies)
        self.n = len(self.policies)

    def reset(self, infos: Mapping[str, Any]) -> None:
        for i, policy in enumerate(self.policies):
            policy.reset(_row(infos, i))

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        if obs.ndim < 1 or obs.shape[0] != self.n:
            raise ValueError(f"observations must have {self.n} rows (one per sub-env), got shape {obs.shape}")
        return np.stack([np.asarray(p.act(o), dtype=np.float64) for p, o in zip(self.policies, obs)])

    def observe(self, infos: Mapping[str, Any]) -> None:
        for i, policy in enumerate(self.policies):
            policy.observe(_row(infos, i))

    def diagnostics(self) -> list[dict[str, Any]]:
        return [p.diagnostics() for p in self.policies]
