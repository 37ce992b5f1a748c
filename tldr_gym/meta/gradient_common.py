"""What the gradient-based learners (MAML, ANIL, CoDA) share: a NumPy predictor and batch sampling."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from tldr_gym.meta.base import Predictor
from tldr_gym.meta.common import as_batch
from tldr_gym.meta.nets import NumpyMLP


class NetworkPredictor(Predictor):
    """One task as a plain network ``y = s * f(x; theta_task)``, evaluated in NumPy."""

    def __init__(self, params: Mapping[str, torch.Tensor], activation: str, input_mean, input_std,
                 output_scale: float, input_dim: int, support_loss: float | None = None):
        self.net = NumpyMLP(params, activation, input_mean, input_std)
        self.output_scale = float(output_scale)
        self.input_dim = input_dim
        self.support_loss = support_loss
        """the relative support-set MSE after the last adaptation step (None for a prior)"""

    def predict(self, x: np.ndarray) -> np.ndarray:
        xb, single = as_batch(x, self.input_dim)
        y = self.net(xb) * self.output_scale
        return y[0] if single else y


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
