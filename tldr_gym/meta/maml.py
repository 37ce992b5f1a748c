"""MAML (second order) and ANIL (the head adapts, the body is shared), written with ``torch.func``.

Meta-training: each outer Adam step draws, per training task, a support set of ``train_shots``
points and a query set; ``inner_steps`` SGD steps on the support loss adapt the parameters
(``torch.func.grad``, batched over tasks with ``torch.func.vmap``); the outer loss is the query
loss of the adapted parameters, differentiated through the inner steps (second order unless
``first_order``). Adaptation at test time is ``adapt_steps`` (50, as in the paper) SGD steps.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.func import grad, vmap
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
from tldr_gym.meta.gradient_common import NetworkPredictor, gather_points, sample_batch
from tldr_gym.meta.nets import check_activation, init_mlp, input_statistics, layer_sizes, mlp_forward, n_layers, torch_dtype


@dataclass
class MAMLConfig:
    """MAML / ANIL hyper-parameters (network as the paper's: 2 x 8 tanh, Adam, 5000 steps)."""

    hidden: tuple[int, ...] = (8, 8)
    """hidden layer widths"""
    activation: str = "tanh"
    """hidden activation: tanh, relu or softplus"""
    steps: int = 5000
    """outer Adam steps of meta-training"""
    lr: float = 3e-3
    """outer Adam learning rate"""
    inner_lr: float = 0.1
    """SGD step size of the inner loop and of test-time adaptation (on the normalised loss)"""
    inner_steps: int = 5
    """inner SGD steps during meta-training"""
    adapt_steps: int = 50
    """SGD steps of test-time adaptation (the paper's 50)"""
    train_shots: int = 10
    """support points per task and outer step during meta-training"""
    query_points: int = 100
    """query points per task and outer step during meta-training"""
    first_order: bool = False
    """drop the second-order terms (FOMAML)"""
    head_only: bool = False
    """ANIL: adapt the last layer only"""
    dtype: str = "float32"
    """torch dtype of meta-training"""
    seed: int = 0
    """seed of the initialisation and of the support/query draws"""

    def __post_init__(self) -> None:
        self.hidden = tuple(self.hidden)
        layer_sizes(1, self.hidden, 1)
        check_activation(self.activation)
        check_positive_int("steps", self.steps, minimum=0)
        check_positive("lr", self.lr)
        check_positive("inner_lr", self.inner_lr)
        check_positive_int("inner_steps", self.inner_steps)
        check_positive_int("adapt_steps", self.adapt_steps, minimum=0)
        check_positive_int("train_shots", self.train_shots)
        check_positive_int("query_points", self.query_points)
        torch_dtype(self.dtype)
        check_positive_int("seed", self.seed, minimum=0)


class MAML(MetaLearner):
    """Model-agnostic meta-learning of ``y = f(x; theta)`` (``head_only`` gives ANIL)."""

    name = "maml"

    def __init__(self, input_dim: int, n_outputs: int, config: MAMLConfig | None = None):
        self.config = config if config is not None else self._default_config()
        self.input_dim, self.n_outputs = int(input_dim), int(n_outputs)
        self._dtype = torch_dtype(self.config.dtype)
        self._sizes = layer_sizes(self.input_dim, self.config.hidden, self.n_outputs)
        self._gen = torch.Generator().manual_seed(self.config.seed)
        self.params = init_mlp(self._sizes, self._gen, self._dtype)
        self.input_mean = torch.zeros(self.input_dim, dtype=self._dtype)
        self.input_std = torch.ones(self.input_dim, dtype=self._dtype)
        self.output_scale = 1.0
        self.history: list[dict[str, float]] = []

    @staticmethod
    def _default_config() -> MAMLConfig:
        return MAMLConfig()

    def _adapted_names(self) -> list[str]:
        if self.config.head_only:
            last = n_layers(self.params) - 1
            return [f"layer{last}.weight", f"layer{last}.bias"]
        return list(self.params)

    def _forward(self, params, x):
        return mlp_forward(params, x, self.config.activation, self.input_mean, self.input_std)

    def _support_loss(self, adapted, fixed, x, y):
        pred = self._forward({**fixed, **adapted}, x)
        return ((pred - y) ** 2).mean()

    def _inner(self, adapted, fixed, x, y, steps, create_graph):
        g_fn = grad(self._support_loss)
        lr = self.config.inner_lr
        for _ in range(steps):
            g = g_fn(adapted, fixed, x, y)
            if not create_graph:
                g = {k: v.detach() for k, v in g.items()}
            adapted = {k: adapted[k] - lr * g[k] for k in adapted}
        return adapted

    # -- meta-training ----------------------------------------------------------------------------
    def meta_train(self, tasks: Sequence[TaskData], progress: bool = False) -> "MAML":
        cfg = self.config
        tasks = check_tasks(tasks, self.input_dim, self.n_outputs)
        x_all, y_all = stack_xy(tasks)
        mean, std = input_statistics(x_all)
        self.input_mean = torch.from_numpy(mean).to(self._dtype)
        self.input_std = torch.from_numpy(std).to(self._dtype)
        self.output_scale = float(np.sqrt(np.mean(y_all**2))) or 1.0
        X, Y, M = pad_tasks(tasks)
        X, Y = X.to(self._dtype), (Y / self.output_scale).to(self._dtype)
        self._gen = torch.Generator().manual_seed(self.config.seed)
        self.params = init_mlp(self._sizes, self._gen, self._dtype)
        names = self._adapted_names()
        for p in self.params.values():
            p.requires_grad_(True)
        opt = torch.optim.Adam(list(self.params.values()), lr=cfg.lr)
        create_graph = not cfg.first_order

        def task_query_loss(adapted, fixed, xs, ys, xq, yq):
            adapted = self._inner(adapted, fixed, xs, ys, cfg.inner_steps, create_graph)
            pred = self._forward({**fixed, **adapted}, xq)
            return ((pred - yq) ** 2).mean()

        batched = vmap(task_query_loss, in_dims=(None, None, 0, 0, 0, 0))
        self.history = []
        bar = tqdm(range(cfg.steps), desc=f"{self.name} meta-train", disable=not progress, leave=False)
        for i in bar:
            sup, qry = sample_batch(M, cfg.train_shots, cfg.query_points, self._gen)
            xs, ys = gather_points(X, sup), gather_points(Y, sup)
            xq, yq = gather_points(X, qry), gather_points(Y, qry)
            adapted = {k: self.params[k] for k in names}
            fixed = {k: v for k, v in self.params.items() if k not in adapted}
            opt.zero_grad(set_to_none=True)
            loss = batched(adapted, fixed, xs, ys, xq, yq).mean()
            loss.backward()
            opt.step()
            if (i + 1) % 100 == 0 or i == cfg.steps - 1:
                self.history.append({"step": i + 1, "query_relative_mse": float(loss.detach())})
                if progress:
                    bar.set_postfix(query=f"{float(loss.detach()):.2e}")
        for p in self.params.values():
            p.requires_grad_(False)
        return self

    # -- adaptation -------------------------------------------------------------------------------
    def _predictor(self, params, support_loss=None) -> NetworkPredictor:
        return NetworkPredictor(params, self.config.activation, self.input_mean.numpy(), self.input_std.numpy(),
                                self.output_scale, self.input_dim, support_loss)

    def prior(self) -> NetworkPredictor:
        """The meta-initialisation."""
        return self._predictor(self.params)

    def adapt(self, x: np.ndarray, y: np.ndarray, steps: int | None = None) -> NetworkPredictor:
        """``steps`` (default ``config.adapt_steps``) SGD steps from the meta-initialisation."""
        steps = self.config.adapt_steps if steps is None else check_positive_int("steps", steps, minimum=0)
        x, y = check_xy(x, y, self.input_dim, self.n_outputs, what="support set")
        if x.shape[0] == 0:
            warnings.warn("empty support set: returning the prior", RuntimeWarning, stacklevel=2)
            return self.prior()
        xt = torch.from_numpy(x).to(self._dtype)
        yt = torch.from_numpy(y / self.output_scale).to(self._dtype)
        names = self._adapted_names()
        adapted = {k: self.params[k].detach() for k in names}
        fixed = {k: v.detach() for k, v in self.params.items() if k not in adapted}
        with torch.no_grad():
            for step in range(steps):
                new = self._inner(adapted, fixed, xt, yt, 1, create_graph=False)
                if not all(bool(torch.all(torch.isfinite(v))) for v in new.values()):
                    warnings.warn(f"{self.name} adaptation diverged at step {step + 1} of {steps} "
                                  "(inner_lr too large for this support set): keeping the last finite "
                                  "parameters", RuntimeWarning, stacklevel=2)
                    break
                adapted = new
            loss = float(self._support_loss(adapted, fixed, xt, yt))
        return self._predictor({**fixed, **adapted}, loss)

    # -- checkpoints -----------------------------------------------------------------------------
    def save(self, directory: str | Path, metadata: dict[str, Any] | None = None) -> Path:
        tensors = {f"net.{k}": v for k, v in self.params.items()}
        tensors["input_mean"], tensors["input_std"] = self.input_mean, self.input_std
        header = learner_header(self, metadata)
        return write_checkpoint(directory, self.name, header, tensors)

    @classmethod
    def load(cls, directory: str | Path) -> "MAML":
        meta, tensors = read_checkpoint(directory)
        return cls._from_checkpoint(meta, tensors, str(directory))

    @classmethod
    def _from_checkpoint(cls, meta, tensors, where):
        self = learner_from_header(cls, MAMLConfig, meta, where)
        expected = {f"net.{k}": tuple(v.shape) for k, v in self.params.items()}
        expected["input_mean"] = expected["input_std"] = (self.input_dim,)
        expect_shapes(tensors, expected, where)
        self.params = {k[4:]: v.to(self._dtype) for k, v in tensors.items() if k.startswith("net.")}
        self.input_mean = tensors["input_mean"].to(self._dtype)
        self.input_std = tensors["input_std"].to(self._dtype)
        self.history = list(meta.get("history", []))
        return self


class ANIL(MAML):
    """Almost no inner loop: MAML whose inner loop adapts the last layer only."""

    name = "anil"

    def __init__(self, input_dim: int, n_outputs: int, config: MAMLConfig | None = None):
        config = config if config is not None else MAMLConfig(head_only=True)
        if not config.head_only:
            raise ValueError("ANIL adapts the head only: its config needs head_only=True")
        super().__init__(input_dim, n_outputs, config)
