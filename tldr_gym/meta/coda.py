"""CoDA: context-informed dynamics adaptation, ``theta_t = theta + Theta xi_t``.

The hypernetwork is, as in its authors' code, one bias-free linear map ``Theta`` from a context
``xi_t`` of dimension ``context_dim`` (here r, the rank) to the network's parameters. Meta-training
is Adam jointly over ``theta``, ``Theta`` and one context per training task, with the authors'
penalties: ``lambda_context * |xi_t|^2`` on the contexts and ``lambda_hyper * |Theta|^2`` (plus an
optional group norm ``lambda_hyper_group * sum_j |Theta_j|``, one group per network parameter) on
the hypernetwork. Adaptation fits a new context by ``adapt_steps`` Adam steps, from the mean
training context, with ``theta`` and ``Theta`` frozen.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from tldr_gym.meta.base import MetaLearner, TaskData
from tldr_gym.meta.common import (
    check_positive,
    check_positive_int,
    check_tasks,
    check_xy,
    learner_from_header,
    learner_header,
    expect_shapes,
    pad_tasks,
    read_checkpoint,
    stack_xy,
    write_checkpoint,
)
from tldr_gym.meta.gradient_common import NetworkPredictor
from tldr_gym.meta.nets import check_activation, init_mlp, input_statistics, layer_sizes, torch_dtype


@dataclass
class CoDAConfig:
    """CoDA hyper-parameters (network as the paper's: 2 x 8 tanh, Adam, 5000 steps)."""

    context_dim: int = 2
    """dimension of the context xi (the rank r)"""
    hidden: tuple[int, ...] = (8, 8)
    """hidden layer widths"""
    activation: str = "tanh"
    """hidden activation: tanh, relu or softplus"""
    steps: int = 5000
    """Adam steps of meta-training (full batch)"""
    lr: float = 1e-2
    """Adam learning rate of meta-training"""
    lambda_context: float = 1e-4
    """penalty on the squared norm of each context"""
    lambda_hyper: float = 1e-5
    """penalty on the squared Frobenius norm of the hypernetwork Theta"""
    lambda_hyper_group: float = 0.0
    """group-norm penalty on the rows of Theta (one row per network parameter)"""
    adapt_steps: int = 50
    """Adam steps on the context at adaptation"""
    adapt_lr: float = 0.1
    """Adam learning rate on the context at adaptation"""
    dtype: str = "float32"
    """torch dtype of meta-training"""
    seed: int = 0
    """seed of the initialisation"""

    def __post_init__(self) -> None:
        check_positive_int("context_dim", self.context_dim)
        self.hidden = tuple(self.hidden)
        layer_sizes(1, self.hidden, 1)
        check_activation(self.activation)
        check_positive_int("steps", self.steps, minimum=0)
        check_positive("lr", self.lr)
        for name in ("lambda_context", "lambda_hyper", "lambda_hyper_group"):
            check_positive(name, getattr(self, name), allow_zero=True)
        check_positive_int("adapt_steps", self.adapt_steps, minimum=0)
        check_positive("adapt_lr", self.adapt_lr)
        torch_dtype(self.dtype)
        check_positive_int("seed", self.seed, minimum=0)


def _batched_forward(layers, x, activation, mean, std):
    """The MLP with per-task parameters: layers [(W (T, out, in), b (T, out))], x (T, N, d)."""
    act = {"tanh": torch.tanh, "relu": torch.relu, "softplus": torch.nn.functional.softplus}[activation]
    h = (x - mean) / std
    for i, (w, b) in enumerate(layers):
        h = torch.baddbmm(b[:, None, :], h, w.transpose(1, 2))
        if i < len(layers) - 1:
            h = act(h)
    return h


class CoDA(MetaLearner):
    """A network whose parameters move in a learned r-dimensional affine subspace per task."""

    name = "coda"

    def __init__(self, input_dim: int, n_outputs: int, config: CoDAConfig | None = None):
        self.config = config if config is not None else CoDAConfig()
        self.input_dim, self.n_outputs = int(input_dim), int(n_outputs)
        self._dtype = torch_dtype(self.config.dtype)
        self._sizes = layer_sizes(self.input_dim, self.config.hidden, self.n_outputs)
        self._shapes = [((b, a), (b,)) for a, b in zip(self._sizes[:-1], self._sizes[1:])]
        self.n_params = sum(a * b + b for a, b in zip(self._sizes[:-1], self._sizes[1:]))
        self._init(torch.Generator().manual_seed(self.config.seed))
        self.contexts = torch.zeros(0, self.config.context_dim, dtype=self._dtype)
        self.input_mean = torch.zeros(self.input_dim, dtype=self._dtype)
        self.input_std = torch.ones(self.input_dim, dtype=self._dtype)
        self.output_scale = 1.0
        self.history: list[dict[str, float]] = []

    def _init(self, gen: torch.Generator) -> None:
        params = init_mlp(self._sizes, gen, self._dtype)
        self.theta = torch.cat([v.reshape(-1) for k in sorted(params, key=_layer_key) for v in [params[k]]])
        r = self.config.context_dim
        bound = 1.0 / np.sqrt(r)
        self.hyper = ((torch.rand(self.n_params, r, generator=gen, dtype=torch.float64) * 2 - 1) * 0.1 * bound).to(self._dtype)
        self._gen = gen

    def _layers(self, flat: torch.Tensor):
        """Split flat parameters (T, P) into [(W (T, out, in), b (T, out))]."""
        out, i = [], 0
        T = flat.shape[0]
        for (ws, bs) in self._shapes:
            nw, nb = ws[0] * ws[1], bs[0]
            out.append((flat[:, i : i + nw].reshape(T, *ws), flat[:, i + nw : i + nw + nb]))
            i += nw + nb
        return out

    def _params_dict(self, flat: torch.Tensor) -> dict[str, torch.Tensor]:
        return {
            name: t[0]
            for li, (w, b) in enumerate(self._layers(flat[None]))
            for name, t in ((f"layer{li}.weight", w), (f"layer{li}.bias", b))
        }

    def _task_params(self, xi: torch.Tensor) -> torch.Tensor:
        return self.theta + xi @ self.hyper.T

    def _predict_norm(self, xi: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
        return _batched_forward(self._layers(self._task_params(xi)), X, self.config.activation,
                                self.input_mean, self.input_std)

    def _penalty(self, xi: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        pen = cfg.lambda_context * (xi**2).sum(-1).mean() + cfg.lambda_hyper * (self.hyper**2).sum()
        if cfg.lambda_hyper_group > 0:
            pen = pen + cfg.lambda_hyper_group * self.hyper.norm(dim=1).sum()
        return pen

    # -- meta-training ----------------------------------------------------------------------------
    def meta_train(self, tasks: Sequence[TaskData], progress: bool = False) -> "CoDA":
        cfg = self.config
        tasks = check_tasks(tasks, self.input_dim, self.n_outputs)
        x_all, y_all = stack_xy(tasks)
        mean, std = input_statistics(x_all)
        self.input_mean = torch.from_numpy(mean).to(self._dtype)
        self.input_std = torch.from_numpy(std).to(self._dtype)
        self.output_scale = float(np.sqrt(np.mean(y_all**2))) or 1.0
        X, Y, M = pad_tasks(tasks)
        X, Y, M = X.to(self._dtype), (Y / self.output_scale).to(self._dtype), M.to(self._dtype)
        self._init(torch.Generator().manual_seed(cfg.seed))
        xi = torch.zeros(len(tasks), cfg.context_dim, dtype=self._dtype, requires_grad=True)
        self.theta.requires_grad_(True)
        self.hyper.requires_grad_(True)
        opt = torch.optim.Adam([self.theta, self.hyper, xi], lr=cfg.lr)
        denom = M.sum() * self.n_outputs
        self.history = []
        bar = tqdm(range(cfg.steps), desc="coda meta-train", disable=not progress, leave=False)
        for i in bar:
            opt.zero_grad(set_to_none=True)
            mse = (((self._predict_norm(xi, X) - Y) ** 2) * M[..., None]).sum() / denom
            loss = mse + self._penalty(xi)
            loss.backward()
            opt.step()
            if (i + 1) % 100 == 0 or i == cfg.steps - 1:
                self.history.append({"step": i + 1, "relative_mse": float(mse.detach())})
                if progress:
                    bar.set_postfix(rel_mse=f"{float(mse.detach()):.2e}")
        self.theta = self.theta.detach()
        self.hyper = self.hyper.detach()
        self.contexts = xi.detach().clone()
        return self

    # -- adaptation -------------------------------------------------------------------------------
    def _mean_context(self) -> torch.Tensor:
        if self.contexts.shape[0] == 0:
            return torch.zeros(self.config.context_dim, dtype=self._dtype)
        return self.contexts.mean(0)

    def _predictor(self, xi: torch.Tensor, support_loss=None) -> NetworkPredictor:
        params = self._params_dict(self._task_params(xi[None].detach())[0])
        return NetworkPredictor(params, self.config.activation, self.input_mean.numpy(), self.input_std.numpy(),
                                self.output_scale, self.input_dim, support_loss)

    def prior(self) -> NetworkPredictor:
        """The network at the mean training context."""
        return self._predictor(self._mean_context())

    def adapt(self, x: np.ndarray, y: np.ndarray, steps: int | None = None) -> NetworkPredictor:
        """``steps`` (default ``config.adapt_steps``) Adam steps on the context alone."""
        cfg = self.config
        steps = cfg.adapt_steps if steps is None else check_positive_int("steps", steps, minimum=0)
        x, y = check_xy(x, y, self.input_dim, self.n_outputs, what="support set")
        if x.shape[0] == 0:
            warnings.warn("empty support set: returning the prior", RuntimeWarning, stacklevel=2)
            return self.prior()
        xt = torch.from_numpy(x).to(self._dtype)[None]
        yt = torch.from_numpy(y / self.output_scale).to(self._dtype)[None]
        xi = self._mean_context()[None].clone().requires_grad_(True)
        opt = torch.optim.Adam([xi], lr=cfg.adapt_lr)
        loss = torch.zeros(())
        for _ in range(steps):
            opt.zero_grad(set_to_none=True)
            loss = ((self._predict_norm(xi, xt) - yt) ** 2).mean() + cfg.lambda_context * (xi**2).sum()
            loss.backward()
            opt.step()
        with torch.no_grad():
            final = float(((self._predict_norm(xi, xt) - yt) ** 2).mean())
        return self._predictor(xi[0].detach(), final)

    # -- checkpoints -----------------------------------------------------------------------------
    def save(self, directory: str | Path, metadata: dict[str, Any] | None = None) -> Path:
        tensors = {
            "theta": self.theta,
            "hyper": self.hyper,
            "contexts": self.contexts,
            "input_mean": self.input_mean,
            "input_std": self.input_std,
        }
        header = learner_header(self, metadata)
        return write_checkpoint(directory, self.name, header, tensors)

    @classmethod
    def load(cls, directory: str | Path) -> "CoDA":
        meta, tensors = read_checkpoint(directory)
        return cls._from_checkpoint(meta, tensors, str(directory))

    @classmethod
    def _from_checkpoint(cls, meta, tensors, where):
        self = learner_from_header(cls, CoDAConfig, meta, where)
        r = self.config.context_dim
        T = tensors["contexts"].shape[0] if "contexts" in tensors else 0
        expect_shapes(tensors, {
            "theta": (self.n_params,), "hyper": (self.n_params, r), "contexts": (T, r),
            "input_mean": (self.input_dim,), "input_std": (self.input_dim,),
        }, where)
        self.theta = tensors["theta"].to(self._dtype)
        self.hyper = tensors["hyper"].to(self._dtype)
        self.contexts = tensors["contexts"].to(self._dtype)
        self.input_mean = tensors["input_mean"].to(self._dtype)
        self.input_std = tensors["input_std"].to(self._dtype)
        self.history = list(meta.get("history", []))
        return self


def _layer_key(name: str) -> tuple[int, int]:
    layer, kind = name[5:].split(".")
    return int(layer), 0 if kind == "weight" else 1
