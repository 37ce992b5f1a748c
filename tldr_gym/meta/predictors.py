"""The task-linear predictor ``y = V(x) w (+ b(x))`` shared by TLDR and the controllers."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tldr_gym.meta.interface import Predictor
from tldr_gym.meta.validation import as_batch

FeatureMap = Callable[[np.ndarray], np.ndarray]
"""``V``: inputs (N, d) -> features (N, m, r)"""


class LinearPredictor(Predictor):
    """One task as ``y = V(x) w (+ b(x))``, with an optional Gaussian belief ``w ~ N(weights, covariance)``.

    All NumPy: safe to call in a 1 kHz control loop.

    Parameters
    ----------
    features
        ``V``: (N, d) -> (N, m, r), called on a batch.
    weights
        ``w`` (r,), finite. Mutable: an online estimator may assign ``predictor.weights = w``.
    bias
        An optional task-independent term ``b``: (N, d) -> (N, m).
    covariance
        The weights' covariance (r, r), needed by :meth:`predict_with_std`.
    noise_var
        The observation noise variance (units of ``y`` squared), added by :meth:`predict_with_std`.
    input_dim
        ``d``: inputs are then checked for shape and finiteness; None passes them through as given.
    """

    def __init__(
        self,
        features: FeatureMap,
        weights: np.ndarray,
        bias: Callable[[np.ndarray], np.ndarray] | None = None,
        covariance: np.ndarray | None = None,
        noise_var: float | None = None,
        input_dim: int | None = None,
    ):
        self._features = features
        self.bias = bias
        self.weights = weights
        r = self._weights.shape[0]
        if covariance is not None:
            covariance = np.asarray(covariance, dtype=np.float64)
            if covariance.shape != (r, r) or not np.all(np.isfinite(covariance)):
                raise ValueError(f"covariance must be a finite ({r}, {r}) matrix, got shape {covariance.shape}")
        self.covariance = covariance
        if noise_var is not None:
            noise_var = float(noise_var)
            if not (np.isfinite(noise_var) and noise_var >= 0):
                raise ValueError(f"noise_var = {noise_var!r} is invalid; valid range is [0, inf)")
        self.noise_var = noise_var
        self.input_dim = input_dim
        self.fell_back = False
        """whether adaptation fell back (to the prior or the best finite model seen)"""
        self.support_loss: float | None = None
        """the support-set MSE over the squared output scale after adaptation (None for a prior)"""

    @property
    def weights(self) -> np.ndarray:
        """``w`` (r,)."""
        return self._weights

    @weights.setter
    def weights(self, value: np.ndarray) -> None:
        w = np.array(value, dtype=np.float64).reshape(-1)
        if not np.isfinite(w).all():
            raise ValueError(f"weights must be finite, got {w}")
        self._weights = w

    def assign_weights(self, w: np.ndarray) -> None:
        """Take ``w`` as the weights as it is, without a copy or a check: for an online estimator
        that built the finite (r,) float64 vector itself and hands it over (a 1 kHz control loop;
        the :attr:`weights` setter copies and checks)."""
        self._weights = w

    def _batch(self, x: np.ndarray) -> tuple[np.ndarray, bool]:
        if self.input_dim is not None:
            return as_batch(x, self.input_dim)
        x = np.asarray(x, dtype=np.float64)
        single = x.ndim == 1
        if single:
            x = x[None, :]
        if x.ndim != 2:
            raise ValueError(f"inputs x must have shape (N, d) or (d,), got {x.shape}")
        return x, single

    def features(self, x: np.ndarray) -> np.ndarray:
        """``V(x)``: (N, m, r) for x (N, d), or (m, r) for a single point (d,)."""
        xb, single = self._batch(x)
        v = self._features(xb)
        return v[0] if single else v

    def _mean(self, xb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v = self._features(xb)
        if v.ndim != 3 or v.shape[-1] != self._weights.shape[0]:
            raise ValueError(f"features must have shape (N, m, {self._weights.shape[0]}), got {v.shape}")
        y = v @ self._weights
        if self.bias is not None:
            y = y + self.bias(xb)
        return y, v

    def predict(self, x: np.ndarray) -> np.ndarray:
        """``V(x) w (+ b(x))``: (N, m) for x (N, d), or (m,) for a single point (d,)."""
        xb, single = self._batch(x)
        y, _ = self._mean(xb)
        return y[0] if single else y

    def predict_with_std(self, x: np.ndarray, include_noise: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Predictive mean and standard deviation, both (N, m) (or (m,) for one point).

        The variance is ``diag(V Sigma V^T)`` (the weight uncertainty) plus the noise variance
        when ``include_noise``.
        """
        if self.covariance is None:
            raise ValueError("predict_with_std needs a weight covariance; this predictor was built without one")
        if include_noise and self.noise_var is None:
            raise ValueError("predict_with_std(include_noise=True) needs noise_var; this predictor has none")
        xb, single = self._batch(x)
        y, v = self._mean(xb)
        var = np.einsum("nmr,rs,nms->nm", v, self.covariance, v)
        if include_noise:
            var = var + self.noise_var
        std = np.sqrt(np.maximum(var, 0.0))
        return (y[0], std[0]) if single else (y, std)
