"""The torch-free types of the meta-learning interface: one task's data and an adapted model.

The controllers and the data collection use these alone, so running a controller (or building
the CLI's parser) imports no torch; :mod:`tldr_gym.meta.base` re-exports both beside
:class:`~tldr_gym.meta.base.MetaLearner`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class TaskData:
    """One task's dataset: inputs ``x`` (N, d), targets ``y`` (N, m) and, when known, the
    task's true weights ``w*`` (r,) and physical parameters."""

    x: np.ndarray
    y: np.ndarray
    true_weights: np.ndarray | None = None
    params: Any = None


class Predictor(ABC):
    """An adapted (or prior) model of one task."""

    @abstractmethod
    def predict(self, x: np.ndarray) -> np.ndarray:
        """Targets for inputs ``x`` (N, d): shape (N, m)."""
