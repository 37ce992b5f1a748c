"""What the gradient-based learners (MAML, ANIL, CoDA) share: a NumPy predictor, batch sampling
and the guard that keeps test-time adaptation finite."""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from tldr_gym.meta.base import Predictor
from tldr_gym.meta.common import as_batch
from tldr_gym.meta.nets import NumpyMLP

#: adaptation stops once the support loss exceeds this many times the prior's (diverging)
DIVERGENCE_FACTOR = 1e3


class NetworkPredictor(Predictor):
    """One task as a plain network ``y = s * f(x; theta_task)``, evaluated in NumPy."""

    def __init__(
        self,
        params: Mapping[str, torch.Tensor],
        activation: str,
        input_mean,
        input_std,
        output_scale: float,
        input_dim: int,
        support_loss: float | None = None,
    ):
        self.net = NumpyMLP(params, activation, input_mean, input_std)
        self.output_scale = float(output_scale)
        self.input_dim = input_dim
        self.support_loss = support_loss
        """the support-set MSE over the squared output scale after adaptation (None for a prior)"""
        self.fell_back = False
        """whether adaptation fell back (to the prior or the best finite model seen)"""

    @classmethod
    def of(
        cls, learner: Any, params: Mapping[str, torch.Tensor], support_loss: float | None = None
    ) -> NetworkPredictor:
        """The network ``params`` with ``learner``'s activation, input standardisation and output scale."""
        return cls(
            params,
            learner.config.activation,
            learner.input_mean.numpy(),
            learner.input_std.numpy(),
            learner.output_scale,
            learner.input_dim,
            support_loss,
        )

    def predict(self, x: np.ndarray) -> np.ndarray:
        xb, single = as_batch(x, self.input_dim)
        y = self.net(xb) * self.output_scale
        return y[0] if single else y


class AdaptationGuard:
    """Watches the support loss along a gradient adaptation and decides what it returns.

    The learner reports the loss of each state before stepping from it (:meth:`before_step`)
    and the loss of the last state (:meth:`final`). Adaptation falls back, with a
    ``RuntimeWarning``, when a loss or a state is not finite, when the loss exceeds
    ``DIVERGENCE_FACTOR`` times the prior's, or when the last state's loss is above the prior's:
    it then returns the lowest-loss finite state seen, or the prior itself if the prior's own
    support loss is not finite (inputs or targets out of the model's range).
    """

    def __init__(self, method: str, steps: int):
        self.method, self.steps = method, steps
        self.prior_loss: float | None = None
        self.best: Any = None
        self.best_loss = math.inf
        self.final_loss: float | None = None
        self.fell_back = False
        self.prior_unusable = False

    def _fall_back(self, why: str) -> None:
        self.fell_back = True
        keep = "returning the prior" if self.prior_unusable else "keeping the best finite parameters seen"
        warnings.warn(f"{self.method} adaptation: {why}; {keep}", RuntimeWarning, stacklevel=4)

    def _prior(self, loss: float) -> bool:
        self.prior_loss = loss
        if not math.isfinite(loss):
            self.prior_unusable = True
            self._fall_back(f"the prior's support loss is {loss} (inputs or targets out of range)")
            return False
        return True

    def before_step(self, step: int, loss: float, state: Any) -> bool:
        """Record ``state`` and its support ``loss`` before step ``step``; False: stop here."""
        if step == 0 and not self._prior(loss):
            return False
        if math.isfinite(loss) and loss < self.best_loss:
            self.best, self.best_loss = state, loss
        if not math.isfinite(loss):
            self._fall_back(f"the support loss is {loss} at step {step} of {self.steps}")
            return False
        assert self.prior_loss is not None  # set by _prior at step 0
        if loss > DIVERGENCE_FACTOR * self.prior_loss:
            self._fall_back(
                f"the support loss diverged to {loss:.3g} at step {step} of {self.steps} "
                f"(the prior's: {self.prior_loss:.3g}; the step size is too large for this support set)"
            )
            return False
        return True

    def non_finite(self, step: int, what: str) -> None:
        """Step ``step`` produced non-finite ``what``."""
        self._fall_back(f"step {step + 1} of {self.steps} produced non-finite {what}")

    def final(self, loss: float, state: Any) -> None:
        """The support loss of the last state, after every step ran."""
        self.final_loss = loss
        if self.prior_loss is None:  # no steps: the last state is the prior
            if self._prior(loss):
                self.best, self.best_loss = state, loss
            return
        if not (math.isfinite(loss) and loss <= self.prior_loss):
            self._fall_back(f"the support loss ended at {loss:.3g}, above the prior's {self.prior_loss:.3g}")

    def result(self, state: Any) -> tuple[Any, float | None]:
        """The state to return and its support loss (``state`` itself unless it fell back)."""
        if self.fell_back:
            return self.best, self.best_loss
        return state, self.final_loss

    def mark(self, predictor: Any) -> Any:
        predictor.fell_back = self.fell_back
        if self.prior_unusable:
            predictor.support_loss = self.prior_loss
        return predictor


def sample_batch(M: torch.Tensor, n_support: int, n_query: int, generator: torch.Generator):
    """Per task, ``n_support`` and ``n_query`` distinct valid indices (masked padding excluded).

    Returns index tensors (T, n_support) and (T, n_query); a task with fewer valid points than
    ``n_support + n_query`` reuses points in its query set.
    """
    T, N = M.shape
    keys = torch.rand(T, N, generator=generator, dtype=torch.float64) + (M.to(torch.float64) > 0)
    order = keys.argsort(dim=1, descending=True)
    n_valid = M.sum(1).long().clamp_min(1)
    sup = order[:, :n_support]
    q = torch.arange(n_support, n_support + n_query).expand(T, n_query)
    q = n_support + (q - n_support) % (n_valid[:, None] - n_support).clamp_min(1)
    q = torch.minimum(q, n_valid[:, None] - 1)
    return sup, torch.gather(order, 1, q)


def gather_points(X: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    return torch.gather(X, 1, idx[..., None].expand(-1, -1, X.shape[-1]))
