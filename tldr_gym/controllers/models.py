"""Inverse-dynamics models for the control loop: anything with ``predict(x) -> (N, m)``.

The controllers accept any :class:`tldr_gym.meta.base.Predictor`. The task-linear one,
``y = V(x) w``, is :class:`tldr_gym.meta.LinearPredictor`, with the true features ``V*``
(oracle, nominal, the true-regressor baseline) or a TLDR network's NumPy features.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tldr_gym.meta.interface import Predictor
from tldr_gym.meta.predictors import LinearPredictor

FeatureMap = Callable[[np.ndarray], np.ndarray]


class TorqueFunction(Predictor):
    """A predictor from a plain function ``x (N, d) -> y (N, m)`` (tests, custom models)."""

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray]):
        self.fn = fn

    def predict(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self.fn(np.asarray(x, dtype=np.float64)), dtype=np.float64)


__all__ = ["FeatureMap", "LinearPredictor", "TorqueFunction"]
