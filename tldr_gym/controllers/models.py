"""Inverse-dynamics models for the control loop: anything with ``predict(x) -> (N, m)``.

The controllers accept any :class:`tldr_gym.meta.base.Predictor`; :class:`LinearModel` is the
task-linear one, ``y = V(x) w``, with the true features ``V*`` (oracle, nominal, true-regressor
baseline) or a TLDR network's NumPy features.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tldr_gym.meta.base import Predictor

FeatureMap = Callable[[np.ndarray], np.ndarray]


class LinearModel(Predictor):
    """``y = V(x) w (+ b(x))``: a feature map ``V`` ((N, d) -> (N, m, r)), weights ``w`` (r,)
    and an optional task-independent term ``b`` ((N, d) -> (N, m); TLDR's affine variant)."""

    def __init__(self, features: FeatureMap, weights: np.ndarray,
                 bias: Callable[[np.ndarray], np.ndarray] | None = None):
        w = np.array(weights, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(w)):
            raise ValueError(f"weights must be finite, got {w}")
        self.features = features
        self.weights = w
        self.bias = bias

    def predict(self, x: np.ndarray) -> np.ndarray:
        v = self.features(np.asarray(x, dtype=np.float64))
        if v.ndim != 3 or v.shape[-1] != self.weights.shape[0]:
            raise ValueError(
                f"features must have shape (N, m, {self.weights.shape[0]}), got {v.shape}"
            )
        y = v @ self.weights
        return y if self.bias is None else y + self.bias(x)


class TorqueFunction(Predictor):
    """A predictor from a plain function ``x (N, d) -> y (N, m)`` (tests, custom models)."""

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray]):
        self.fn = fn

    def predict(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self.fn(np.asarray(x, dtype=np.float64)), dtype=np.float64)
