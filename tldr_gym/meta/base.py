"""The one interface every meta-learner shares, so benchmarks loop over methods blindly.

A :class:`MetaLearner` is meta-trained on a list of :class:`TaskData`, then
:meth:`MetaLearner.adapt` turns a support set (the shots) into a :class:`Predictor`;
:meth:`MetaLearner.prior` is the predictor before any adaptation (TLDR: the mean training
weights; MAML/ANIL: the meta-initialisation; CoDA: the mean context). Every array crossing this
interface is NumPy float64: ``x`` of shape ``(N, input_dim)``, ``y`` of shape ``(N, m)``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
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


class MetaLearner(ABC):
    """Meta-train on tasks, adapt on a support set, predict."""

    name: str

    @abstractmethod
    def meta_train(self, tasks: Sequence[TaskData], progress: bool = False) -> "MetaLearner":
        """Fit the shared parameters on the training tasks; returns ``self``."""

    @abstractmethod
    def adapt(self, x: np.ndarray, y: np.ndarray) -> Predictor:
        """The predictor adapted to one task from its support set ``(x, y)``."""

    @abstractmethod
    def prior(self) -> Predictor:
        """The predictor before any adaptation."""

    @abstractmethod
    def save(self, directory: str | Path) -> Path:
        """Write a checkpoint (safetensors + JSON) into ``directory``; returns its path."""
