"""TLDR: a task-linear deep representation ``y = V(x; theta) w``, adapted in closed form.

Meta-training follows the paper's Algorithm 1: Adam jointly over the network ``theta`` and one
weight vector ``w_t`` per training task, minimising the mean squared error over all tasks. The
DAIML variant (``inner="least_squares"``) instead solves each task's ridge regression inside the
loop and differentiates through the solve. Adaptation to a new task is Bayesian linear
regression on the learned features: a Gaussian prior fitted to the training weights, the noise
variance estimated from the training residuals, so a prediction carries its standard deviation.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from tldr_gym.meta.base import MetaLearner, Predictor, TaskData
from tldr_gym.meta.common import (
    as_batch,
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
from tldr_gym.meta.nets import (
    NumpyMLP,
    check_activation,
    init_mlp,
    input_statistics,
    layer_sizes,
    mlp_hidden,
    mlp_hidden_t,
    torch_dtype,
)

INNER_MODES = ("adam", "least_squares")
REFINE_MODES = ("joint", "projected")
#: L-BFGS runs in chunks of this many iterations (the callback runs between chunks); the chunking
#: is fixed so a run with a callback trains the same model as one without
LBFGS_CHUNK = 250


@dataclass
class TLDRConfig:
    """TLDR hyper-parameters (defaults: the paper's, 2 x 8 tanh, Adam, 5000 steps)."""

    rank: int | str = 2
    """number r of task weights, or "auto" to infer it from the singular values of the learned weights"""
    hidden: tuple[int, ...] = (8, 8)
    """hidden layer widths"""
    activation: str = "tanh"
    """hidden activation: tanh, relu or softplus"""
    steps: int = 5000
    """Adam steps of meta-training (full batch over all tasks)"""
    lr: float = 1e-2
    """Adam learning rate"""
    final_lr_ratio: float = 0.1
    """the learning rate decays exponentially to lr * final_lr_ratio at the last step (1 = constant)"""
    affine: bool = False
    """task-affine model y = V(x) w + v0(x), with v0 a shared task-independent feature"""
    inner: str = "adam"
    """"adam": Algorithm 1 (w_t are Adam parameters); "least_squares": the DAIML variant (w_t solved in the loop)"""
    inner_ridge: float = 1e-8
    """ridge of the in-loop least-squares solve, relative to the mean diagonal of V^T V"""
    weight_decay: float = 0.0
    """L2 penalty on the task weights w_t (Algorithm 1 only)"""
    prior_scale: float = 1.0
    """scale of the Gaussian prior covariance fitted to the training weights"""
    noise_var: float | None = None
    """observation noise variance for adaptation; None estimates it from the training residuals"""
    max_rank: int = 6
    """with rank="auto": the rank trained first, before truncation"""
    rank_tol: float = 1e-2
    """with rank="auto": keep singular values above rank_tol times the largest"""
    auto_weight_decay: float = 1e-4
    """with rank="auto": L2 penalty on w_t during the first phase (favours a low-rank W)"""
    auto_finetune_steps: int = 1000
    """with rank="auto": Adam steps after truncating to the inferred rank"""
    lbfgs_steps: int = 0
    """L-BFGS iterations after Adam (0 = the paper's Adam-only training); a cheap refinement of small nets"""
    lbfgs_history: int = 50
    """L-BFGS history size (curvature pairs kept)"""
    lbfgs_normalize: bool = False
    """divide the L-BFGS objective by its value at the start of the refinement. torch's L-BFGS
    keeps a curvature pair only if y^T s > 1e-10 (an absolute threshold), so once the relative
    MSE falls to about 1e-6 it stops updating its history and stalls; the normalised objective
    (same minimiser) keeps it updating"""
    balance_outputs: bool = False
    """weight each output's squared error in the meta-training loss by the inverse of its mean
    square over the training set, so that a small output (an elbow torque next to a shoulder
    torque) is fitted to the same relative accuracy as a large one. False: the plain MSE"""
    acceleration_inputs: int = 0
    """k > 0: the last k inputs are accelerations and ``V`` is affine in them,
    ``V(x) = G_0(s) + sum_j a_j G_j(s)`` with ``s`` the other inputs and one network giving every
    ``G_j``: the structure of rigid-body inverse dynamics, ``tau = M(q) q'' + h(q, q')``, for any
    parameters. 0: the paper's generic ``V(x)``"""
    refine: str = "joint"
    """L-BFGS refinement: "joint" over theta and the w_t; "projected" (variable projection) over theta
    only, the w_t solved by least squares on the current features at every evaluation"""
    dtype: str = "float32"
    """torch dtype of meta-training (float32 is faster; adaptation is float64 NumPy either way)"""
    seed: int = 0
    """seed of the network and weight initialisation"""

    def __post_init__(self) -> None:
        torch_dtype(self.dtype)
        if self.rank != "auto":
            check_positive_int("rank", self.rank)
        self.hidden = tuple(self.hidden)
        layer_sizes(1, self.hidden, 1)
        check_activation(self.activation)
        check_positive_int("steps", self.steps, minimum=0)
        check_positive("lr", self.lr)
        check_positive("final_lr_ratio", self.final_lr_ratio)
        if self.inner not in INNER_MODES:
            raise ValueError(f"unknown inner mode {self.inner!r}; valid modes are {', '.join(INNER_MODES)}")
        if self.refine not in REFINE_MODES:
            raise ValueError(f"unknown refine mode {self.refine!r}; valid modes are {', '.join(REFINE_MODES)}")
        check_positive("inner_ridge", self.inner_ridge, allow_zero=True)
        check_positive("weight_decay", self.weight_decay, allow_zero=True)
        check_positive("prior_scale", self.prior_scale)
        if self.noise_var is not None:
            check_positive("noise_var", self.noise_var)
        check_positive_int("max_rank", self.max_rank)
        check_positive("rank_tol", self.rank_tol)
        check_positive("auto_weight_decay", self.auto_weight_decay, allow_zero=True)
        check_positive_int("auto_finetune_steps", self.auto_finetune_steps, minimum=0)
        check_positive_int("seed", self.seed, minimum=0)
        check_positive_int("lbfgs_steps", self.lbfgs_steps, minimum=0)
        check_positive_int("lbfgs_history", self.lbfgs_history)
        check_positive_int("acceleration_inputs", self.acceleration_inputs, minimum=0)
        if not isinstance(self.balance_outputs, bool):
            raise ValueError(f"balance_outputs = {self.balance_outputs!r} is invalid; valid values are true and false")
        if not isinstance(self.lbfgs_normalize, bool):
            raise ValueError(f"lbfgs_normalize = {self.lbfgs_normalize!r} is invalid; valid values are true and false")


class LinearPredictor(Predictor):
    """One task under TLDR: ``y = V(x) w`` with a Gaussian belief ``w ~ N(weights, covariance)``.

    All NumPy: safe to call in a 1 kHz control loop.
    """

    def __init__(self, features: Callable[[np.ndarray], np.ndarray], bias: Callable[[np.ndarray], np.ndarray] | None,
                 weights: np.ndarray, covariance: np.ndarray, noise_var: float, input_dim: int):
        self._features, self._bias = features, bias
        self.weights = np.asarray(weights, dtype=np.float64)
        self.covariance = np.asarray(covariance, dtype=np.float64)
        self.noise_var = float(noise_var)
        self.input_dim = input_dim

    def features(self, x: np.ndarray) -> np.ndarray:
        """``V(x)``: (N, m, r) for x (N, d), or (m, r) for a single point (d,)."""
        xb, single = as_batch(x, self.input_dim)
        v = self._features(xb)
        return v[0] if single else v

    def _mean(self, xb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v = self._features(xb)
        y = v @ self.weights
        if self._bias is not None:
            y = y + self._bias(xb)
        return y, v

    def predict(self, x: np.ndarray) -> np.ndarray:
        xb, single = as_batch(x, self.input_dim)
        y, _ = self._mean(xb)
        return y[0] if single else y

    def predict_with_std(self, x: np.ndarray, include_noise: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Posterior predictive mean and standard deviation, both (N, m) (or (m,) for one point).

        The variance is ``diag(V Sigma V^T)`` (the weight uncertainty) plus the noise variance
        when ``include_noise``.
        """
        xb, single = as_batch(x, self.input_dim)
        y, v = self._mean(xb)
        var = np.einsum("nmr,rs,nms->nm", v, self.covariance, v)
        if include_noise:
            var = var + self.noise_var
        std = np.sqrt(np.maximum(var, 0.0))
        return (y[0], std[0]) if single else (y, std)


class TLDR(MetaLearner):
    """The task-linear deep representation ``y = V(x; theta) w`` (``V`` in R^{m x r})."""

    name = "tldr"

    def __init__(self, input_dim: int, n_outputs: int, config: TLDRConfig | None = None):
        self.config = config if config is not None else TLDRConfig()
        self.input_dim, self.n_outputs = int(input_dim), int(n_outputs)
        self._dtype = torch_dtype(self.config.dtype)
        layer_sizes(self.input_dim, self.config.hidden, self.n_outputs)
        if self.config.acceleration_inputs >= self.input_dim:
            raise ValueError(f"acceleration_inputs = {self.config.acceleration_inputs} is invalid for {self.input_dim} "
                             f"inputs; valid range is [0, {self.input_dim - 1}]")
        self.rank: int = self.config.max_rank if self.config.rank == "auto" else int(self.config.rank)
        self.params: dict[str, torch.Tensor] = {}
        self.input_mean = torch.zeros(self.input_dim, dtype=torch.float64)
        self.input_std = torch.ones(self.input_dim, dtype=torch.float64)
        self.output_scale = 1.0
        self.train_weights = np.zeros((0, self.rank))
        self.noise_var = 1.0
        self.singular_values = np.zeros(0)
        self.history: list[dict[str, float]] = []
        self._head_decay = 0.0
        self._prep = None
        self._np: NumpyMLP | None = None
        self._reset_network(self.rank)

    # -- network -------------------------------------------------------------------------------
    def _n_columns(self, rank: int) -> int:
        return rank + (1 if self.config.affine else 0)

    @property
    def _blocks(self) -> int:
        """Output blocks of the network: ``G_0`` and one ``G_j`` per acceleration input."""
        return 1 + self.config.acceleration_inputs

    @property
    def _net_inputs(self) -> int:
        return self.input_dim - self.config.acceleration_inputs

    def _layer_sizes(self, rank: int) -> list[int]:
        return layer_sizes(self._net_inputs, self.config.hidden, self._blocks * self.n_outputs * self._n_columns(rank))

    def _reset_network(self, rank: int) -> None:
        gen = torch.Generator().manual_seed(self.config.seed)
        self.params = init_mlp(self._layer_sizes(rank), gen, self._dtype)
        self._gen = gen
        self._np = None

    def _combine(self, out, accelerations):
        """``G_0 + sum_j a_j G_j`` from the network's output (n, blocks * w) and the standardised
        accelerations (n, k): (n, w). Works on torch tensors and NumPy arrays alike;
        :meth:`_columns_t` is the same sum features-major."""
        if self.config.acceleration_inputs == 0:
            return out
        out = out.reshape(out.shape[0], self._blocks, -1)
        return out[:, 0] + (accelerations[:, :, None] * out[:, 1:]).sum(1)

    def _torch_columns(self, params: dict[str, torch.Tensor], x: torch.Tensor) -> torch.Tensor:
        lead, d = x.shape[:-1], self._net_inputs
        xn = ((x - self.input_mean) / self.input_std).reshape(-1, x.shape[-1])
        out = self._combine(mlp_hidden(params, xn[:, :d], self.config.activation), xn[:, d:])
        return self.output_scale * out.reshape(*lead, self.n_outputs, self._n_columns(self.rank))

    def _numpy_net(self) -> NumpyMLP:
        """The NumPy copy of the network on the non-acceleration inputs (cached; the
        accelerations' standardisation is cached beside it in ``_np_accel``)."""
        if self._np is None:
            d = self._net_inputs
            mean, std = self.input_mean.numpy().astype(np.float64), self.input_std.numpy().astype(np.float64)
            self._np = NumpyMLP(self.params, self.config.activation, mean[:d], std[:d])
            self._np_accel = (mean[d:], 1.0 / std[d:])
        return self._np

    def _np_columns(self, x: np.ndarray) -> np.ndarray:
        d = self._net_inputs
        out = self._numpy_net()(x[:, :d])
        if self.config.acceleration_inputs:
            mean, inv_std = self._np_accel
            out = self._combine(out, (x[:, d:] - mean) * inv_std)
        return (out * self.output_scale).reshape(x.shape[0], self.n_outputs, self._n_columns(self.rank))

    def features(self, x: np.ndarray) -> np.ndarray:
        """The learned features ``V(x)``, (N, m, r) for x (N, d) or (m, r) for one point; NumPy only."""
        xb, single = as_batch(x, self.input_dim)
        v = self._np_columns(xb)[..., : self.rank]
        return v[0] if single else v

    def bias_feature(self, x: np.ndarray) -> np.ndarray:
        """The shared feature ``v0(x)`` (N, m) of the task-affine model (zeros otherwise)."""
        xb, single = as_batch(x, self.input_dim)
        b = self._np_columns(xb)[..., self.rank] if self.config.affine else np.zeros((xb.shape[0], self.n_outputs))
        return b[0] if single else b

    def features_torch(self, x: torch.Tensor) -> torch.Tensor:
        """``V(x)`` as a differentiable torch tensor (..., m, r)."""
        return self._torch_columns(self.params, x)[..., : self.rank]

    # -- meta-training ----------------------------------------------------------------------------
    def meta_train(
        self,
        tasks: Sequence[TaskData],
        progress: bool = False,
        callback: Callable[[int, "TLDR"], None] | None = None,
        callback_every: int = 100,
    ) -> "TLDR":
        """Algorithm 1 (or DAIML) on ``tasks``; ``callback(step, self)`` runs every
        ``callback_every`` steps and at the end (the identification curves use it)."""
        cfg = self.config
        tasks = check_tasks(tasks, self.input_dim, self.n_outputs)
        x_all, y_all = stack_xy(tasks)
        mean, std = input_statistics(x_all)
        self.input_mean = torch.from_numpy(mean).to(self._dtype)
        self.input_std = torch.from_numpy(std).to(self._dtype)
        self.output_scale = float(np.sqrt(np.mean(y_all**2))) or 1.0
        X, Y, M = (a.to(self._dtype) for a in pad_tasks(tasks))
        self._prep = None
        auto = cfg.rank == "auto"
        self.rank = cfg.max_rank if auto else int(cfg.rank)
        self._reset_network(self.rank)
        T = len(tasks)
        W = torch.randn(T, self.rank, generator=self._gen, dtype=torch.float64).to(self._dtype)
        self.history = []
        wd = cfg.auto_weight_decay if auto else cfg.weight_decay
        self._head_decay = wd if auto else 0.0
        W = self._optimise(X, Y, M, W, cfg.steps, wd, progress, callback, callback_every, offset=0)
        self._head_decay = 0.0
        total = cfg.steps
        if auto:
            W = self._truncate_rank(W, X, M)
            W = self._optimise(X, Y, M, W, cfg.auto_finetune_steps, cfg.weight_decay, progress, callback,
                               callback_every, offset=total)
            total += cfg.auto_finetune_steps
        if cfg.lbfgs_steps > 0:
            if callback is not None:
                self._finish(X, Y, M, W)
                callback(total, self)
            W = self._refine(X, Y, M, W, progress, callback, total)
            total += cfg.lbfgs_steps
        self._finish(X, Y, M, W, project=self._projected())
        self._prep = None  # drop the cached training tensors
        if callback is not None:
            callback(total, self)
        return self

    def _projected(self) -> bool:
        """Whether the final task weights are least-squares solutions on the final features."""
        return self.config.lbfgs_steps > 0 and self.config.refine == "projected"

    def _refine(self, X, Y, M, W, progress, callback=None, offset=0):
        """Full-batch L-BFGS (strong Wolfe line search) from the Adam solution, in chunks of
        ``LBFGS_CHUNK`` iterations; ``callback(step, self)`` runs after every chunk but the last.

        With ``refine="projected"`` (variable projection) L-BFGS moves theta only and every
        evaluation solves the task weights by least squares on the current features: the
        separable problem's reduced objective, much better conditioned than the joint one.
        """
        cfg = self.config
        project = cfg.refine == "projected"
        W = W.clone().requires_grad_(cfg.inner == "adam" and not project)
        for p in self.params.values():
            p.requires_grad_(True)
        opt = torch.optim.LBFGS(
            list(self.params.values()) + ([W] if W.requires_grad else []), lr=1.0,
            max_iter=LBFGS_CHUNK, history_size=cfg.lbfgs_history, line_search_fn="strong_wolfe",
            tolerance_grad=1e-12, tolerance_change=1e-16,
        )
        scale = 1.0
        if cfg.lbfgs_normalize:
            with torch.no_grad():
                start, _, _ = self._loss(X, Y, M, W, cfg.weight_decay, project=project)
            scale = 1.0 / max(float(start), 1e-300)

        def closure():
            opt.zero_grad(set_to_none=True)
            loss, _, _ = self._loss(X, Y, M, W, cfg.weight_decay, project=project)
            if scale != 1.0:
                loss = loss * scale
            loss.backward()
            return loss

        if progress:
            print(f"tldr: {cfg.lbfgs_steps} L-BFGS iterations ({cfg.refine})", flush=True)
        done = 0
        while done < cfg.lbfgs_steps:
            n = min(LBFGS_CHUNK, cfg.lbfgs_steps - done)
            opt.param_groups[0]["max_iter"] = n
            opt.param_groups[0]["max_eval"] = n * 5 // 4
            opt.step(closure)
            done += n
            if done < cfg.lbfgs_steps:
                with torch.no_grad():
                    _, sq, _ = self._loss(X, Y, M, W, 0.0, project=project)
                self.history.append({"step": offset + done, "relative_mse": float(sq) / self.output_scale**2})
                if callback is not None:
                    self._finish(X, Y, M, W, project=project)
                    callback(offset + done, self)
        for p in self.params.values():
            p.requires_grad_(False)
        with torch.no_grad():
            _, sq, _ = self._loss(X, Y, M, W, 0.0, project=project)
        self.history.append({"step": offset + cfg.lbfgs_steps, "relative_mse": float(sq) / self.output_scale**2})
        return W.detach()

    def _task_weights(self, V: torch.Tensor, bias: torch.Tensor | None, Y: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
        """Per-task ridge least squares on features V (T, N, m, r): the DAIML inner solve."""
        T, N, m, r = V.shape
        Phi = (V * M[..., None, None]).reshape(T, N * m, r)
        target = Y if bias is None else Y - bias
        t = (target * M[..., None]).reshape(T, N * m, 1)
        G = Phi.transpose(1, 2) @ Phi
        lam = self.config.inner_ridge * torch.diagonal(G, dim1=1, dim2=2).mean(-1).clamp_min(1e-30)
        G = G + (lam[:, None, None] + 1e-12) * torch.eye(r, dtype=G.dtype)
        return torch.linalg.solve(G, Phi.transpose(1, 2) @ t)[..., 0]

    def _prepared(self, X, Y, M):
        """The training set in the layout of the training loop, computed once per training set:
        standardised inputs as (d, T N) columns (skinny matrix products are about 3x faster
        features-major), targets over ``output_scale`` as (m, T, N), and the mask's weights
        (None when every row is real). The loop then runs the bare network, with no per-step
        normalisation, scaling, masking or transposes."""
        key = (X, Y, M)
        cache = getattr(self, "_prep", None)
        if cache is None or any(a is not b for a, b in zip(cache[0], key)):
            with torch.no_grad():
                Xt = ((X - self.input_mean) / self.input_std).reshape(-1, X.shape[-1]).T.contiguous()
                Yn = (Y / self.output_scale).contiguous()
                Ynt = Yn.permute(2, 0, 1).contiguous()
                Mwt = None if bool(torch.all(M == 1)) else (M / (M.sum() * self.n_outputs))[None].contiguous()
                row_weights = None
                if self.config.balance_outputs:
                    ms = ((Ynt**2) * M[None]).sum((1, 2)) / M.sum()
                    row_weights = (ms.mean() / ms.clamp_min(1e-12 * ms.mean()))[:, None, None]
            cache = (key, Xt, Yn, Ynt, Mwt, row_weights)
            self._prep = cache
        return cache[1:]

    def _columns_t(self, Xt: torch.Tensor) -> torch.Tensor:
        """The network's feature columns over ``output_scale``, features-major: (m c, n) from
        standardised inputs (d, n)."""
        d, k = self._net_inputs, self.config.acceleration_inputs
        out = mlp_hidden_t(self.params, Xt[:d], self.config.activation)
        if k == 0:
            return out
        out = out.reshape(self._blocks, -1, out.shape[-1])
        return out[0] + (Xt[d:, None, :] * out[1:]).sum(0)

    def _loss(self, X, Y, M, W, wd, project: bool = False):
        Xt, Yn, Ynt, Mwt, row_weights = self._prepared(X, Y, M)
        T, N = X.shape[0], X.shape[1]
        m, r, c = self.n_outputs, self.rank, self._n_columns(self.rank)
        cols = self._columns_t(Xt).reshape(m, c, T, N)  # V / output_scale
        V = cols[:, :r]  # (m, r, T, N)
        bias = cols[:, r] if self.config.affine else None  # (m, T, N)
        if project or self.config.inner == "least_squares":
            # scale-free: the same w_t as for V itself
            W = self._task_weights(V.permute(2, 3, 0, 1), None if bias is None else bias.permute(1, 2, 0), Yn, M)
        pred = (V * W.T[None, :, :, None]).sum(1)  # (m, T, N)
        if bias is not None:
            pred = pred + bias
        resid2 = (Ynt - pred) ** 2

        def mean_over_rows(a: torch.Tensor) -> torch.Tensor:
            return a.mean() if Mwt is None else (a * Mwt).sum()

        mse = mean_over_rows(resid2)  # relative MSE
        sq = mse * self.output_scale**2
        loss = mse if row_weights is None else mean_over_rows(resid2 * row_weights)
        if wd > 0 and self.config.inner == "adam" and not project:
            loss = loss + wd * (W**2).sum(-1).mean()
        if self._head_decay > 0:
            # with the L2 on W, the L2 on the head balances the factorisation V(x) W^T: the sum
            # of both penalties is minimised by a low-rank product (a nuclear-norm penalty)
            last = self._last_layer()
            A = self.params[f"layer{last}.weight"].reshape(self._blocks * self.n_outputs, self._n_columns(self.rank), -1)
            loss = loss + self._head_decay * (A[:, : self.rank] ** 2).sum()
        return loss, sq, W

    def _optimise(self, X, Y, M, W, steps, wd, progress, callback, callback_every, offset):
        cfg = self.config
        W = W.clone().requires_grad_(cfg.inner == "adam")
        for p in self.params.values():
            p.requires_grad_(True)
        opt_params = list(self.params.values()) + ([W] if cfg.inner == "adam" else [])
        opt = torch.optim.Adam(opt_params, lr=cfg.lr, fused=True)
        gamma = cfg.final_lr_ratio ** (1.0 / max(steps, 1))
        group = opt.param_groups[0]
        bar = tqdm(range(steps), desc=f"tldr meta-train (r={self.rank})", disable=not progress, leave=False)
        for i in bar:
            opt.zero_grad(set_to_none=True)
            loss, sq, W_used = self._loss(X, Y, M, W, wd)
            loss.backward()
            opt.step()
            group["lr"] = cfg.lr * gamma ** (i + 1)  # exponential decay, as ExponentialLR
            if (i + 1) % 100 == 0 or i == steps - 1:
                mse = float(sq.detach()) / self.output_scale**2
                self.history.append({"step": offset + i + 1, "relative_mse": mse})
                if progress:
                    bar.set_postfix(rel_mse=f"{mse:.2e}")
            if callback is not None and (i + 1) % callback_every == 0 and i < steps - 1:
                self._finish(X, Y, M, W)
                callback(offset + i + 1, self)
        for p in self.params.values():
            p.requires_grad_(False)
        return W.detach()

    def _finish(self, X, Y, M, W, project: bool = False) -> None:
        """Record the training weights, residual noise and singular values after training."""
        with torch.no_grad():
            _, sq, W_used = self._loss(X, Y, M, W.detach(), 0.0, project=project)
        self.train_weights = W_used.detach().to(torch.float64).numpy().copy()
        floor = 1e-12 * self.output_scale**2
        self.noise_var = float(self.config.noise_var) if self.config.noise_var is not None else max(float(sq), floor)
        if self.config.rank != "auto":  # auto keeps the whitened values its truncation used
            self.singular_values = np.linalg.svd(self.train_weights, compute_uv=False)
        self._np = None

    def _last_layer(self) -> int:
        return max(int(n[5:].split(".")[0]) for n in self.params if n.endswith(".weight"))

    def _truncate_rank(self, W: torch.Tensor, X: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
        """Keep the singular directions of W above ``rank_tol``: fold them into the last layer.

        The singular values are those of ``W L`` with ``L L^T`` the Gram matrix of the learned
        features over the training inputs: the singular values of the predictions ``W V(x)^T``,
        which do not change when the network rescales a feature and its weight inversely.
        """
        with torch.no_grad():
            V = self._torch_columns(self.params, X)[..., : self.rank].to(torch.float64)
            Vm = (V * M[..., None, None].to(torch.float64)).reshape(-1, self.rank)
            G = Vm.T @ Vm / M.sum().to(torch.float64)
            G = G + 1e-12 * torch.trace(G) * torch.eye(self.rank, dtype=torch.float64)
            L = torch.linalg.cholesky(G)
            U, S, Qt = torch.linalg.svd(W.to(torch.float64) @ L, full_matrices=False)
        k = max(1, int((S > self.config.rank_tol * S[0]).sum()))
        self.singular_values = S.numpy().copy()
        # V' = V L^-T Q_k, W' = U_k S_k
        Vt = torch.linalg.solve_triangular(L.T, Qt.T[:, :k], upper=True).T.to(self._dtype)
        U, S = U.to(self._dtype), S.to(self._dtype)
        last = self._last_layer()
        A, b = self.params[f"layer{last}.weight"], self.params[f"layer{last}.bias"]
        cols = self._n_columns(self.rank)
        # every block G_j has the same column layout: fold the change of basis into each
        rows = self._blocks * self.n_outputs
        A3, b3 = A.reshape(rows, cols, -1), b.reshape(rows, cols)
        P = Vt[:k]  # (k, r_old): new feature j = sum_i V_i Vt[j, i]
        newA = torch.einsum("mrh,kr->mkh", A3[:, : self.rank], P)
        newb = torch.einsum("mr,kr->mk", b3[:, : self.rank], P)
        if self.config.affine:
            newA = torch.cat([newA, A3[:, self.rank :]], dim=1)
            newb = torch.cat([newb, b3[:, self.rank :]], dim=1)
        self.rank = k
        self.params[f"layer{last}.weight"] = newA.reshape(-1, A.shape[1]).contiguous()
        self.params[f"layer{last}.bias"] = newb.reshape(-1).contiguous()
        self._np = None
        return (U[:, :k] * S[:k]).contiguous()

    # -- adaptation -------------------------------------------------------------------------------
    def _prior_moments(self) -> tuple[np.ndarray, np.ndarray]:
        W = self.train_weights
        r = self.rank
        if W.shape[0] == 0:
            return np.zeros(r), np.eye(r)
        mu = W.mean(axis=0)
        cov = np.atleast_2d(np.cov(W.T, bias=True)) if W.shape[0] > 1 else np.zeros((r, r))
        scale = float(np.mean(W**2)) or 1.0
        cov = cov + 1e-4 * scale * np.eye(r)  # directions the tasks never moved in stay open
        return mu, self.config.prior_scale * cov

    def _predictor(self, w: np.ndarray, cov: np.ndarray) -> LinearPredictor:
        bias = self._bias_np if self.config.affine else None
        return LinearPredictor(self._features_np, bias, w, cov, self.noise_var, self.input_dim)

    def _features_np(self, x: np.ndarray) -> np.ndarray:
        return self._np_columns(x)[..., : self.rank]

    def _bias_np(self, x: np.ndarray) -> np.ndarray:
        return self._np_columns(x)[..., self.rank]

    def prior(self) -> LinearPredictor:
        mu, cov = self._prior_moments()
        return self._predictor(mu, cov)

    def adapt(self, x: np.ndarray, y: np.ndarray) -> LinearPredictor:
        """Closed-form Bayesian linear regression on the support set ``(x, y)``.

        With fewer equations (N m) than r the prior keeps the solution finite, and a warning says so.
        """
        x, y = check_xy(x, y, self.input_dim, self.n_outputs, what="support set")
        r = self.rank
        if x.shape[0] * self.n_outputs < r:
            warnings.warn(
                f"support set gives {x.shape[0] * self.n_outputs} equations for r = {r} weights: "
                "the solution is regularised by the prior", RuntimeWarning, stacklevel=2,
            )
        mu, cov = self._prior_moments()
        if x.shape[0] == 0:
            return self._predictor(mu, cov)
        cols = self._np_columns(x)
        V = cols[..., :r].reshape(-1, r)
        t = y.reshape(-1)
        if self.config.affine:
            t = t - cols[..., r].reshape(-1)
        prior_prec = np.linalg.inv(cov)
        prec = prior_prec + V.T @ V / self.noise_var
        prec = 0.5 * (prec + prec.T)
        rhs = prior_prec @ mu + V.T @ t / self.noise_var
        L = np.linalg.cholesky(prec)
        w = np.linalg.solve(L.T, np.linalg.solve(L, rhs))
        Linv = np.linalg.solve(L, np.eye(r))
        post_cov = Linv.T @ Linv
        return self._predictor(w, post_cov)

    # -- checkpoints -----------------------------------------------------------------------------
    def save(self, directory: str | Path, metadata: dict[str, Any] | None = None) -> Path:
        tensors = {f"net.{k}": v for k, v in self.params.items()}
        tensors["input_mean"] = self.input_mean
        tensors["input_std"] = self.input_std
        tensors["train_weights"] = torch.from_numpy(np.ascontiguousarray(self.train_weights))
        header = learner_header(self, metadata, rank=self.rank, noise_var=self.noise_var,
                                singular_values=[float(s) for s in self.singular_values])
        return write_checkpoint(directory, self.name, header, tensors)

    @classmethod
    def load(cls, directory: str | Path) -> "TLDR":
        meta, tensors = read_checkpoint(directory)
        return cls._from_checkpoint(meta, tensors, str(directory))

    @classmethod
    def _from_checkpoint(cls, meta: dict[str, Any], tensors: dict[str, torch.Tensor], where: str) -> "TLDR":
        self = learner_from_header(cls, TLDRConfig, meta, where)
        try:
            rank = int(meta["rank"])
            self.noise_var = float(meta["noise_var"])
        except (KeyError, TypeError) as exc:
            raise ValueError(f"checkpoint {where}: malformed config ({exc!r})") from None
        check_positive_int("checkpoint rank", rank)
        self.rank = rank
        sizes = self._layer_sizes(rank)
        expected = {}
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            expected[f"net.layer{i}.weight"] = (b, a)
            expected[f"net.layer{i}.bias"] = (b,)
        expected["input_mean"] = (self.input_dim,)
        expected["input_std"] = (self.input_dim,)
        T = tensors["train_weights"].shape[0] if "train_weights" in tensors else 0
        expected["train_weights"] = (T, rank)
        expect_shapes(tensors, expected, where)
        self.params = {k[4:]: v.to(self._dtype) for k, v in tensors.items() if k.startswith("net.")}
        self.input_mean = tensors["input_mean"].to(self._dtype)
        self.input_std = tensors["input_std"].to(self._dtype)
        if not torch.all(self.input_std > 0):
            raise ValueError(f"checkpoint {where}: input_std must be positive")
        self.train_weights = tensors["train_weights"].numpy().copy()
        self.singular_values = np.asarray(meta.get("singular_values", []), dtype=np.float64)
        self.history = list(meta.get("history", []))
        self._np = None
        return self


def infer_rank(weights: np.ndarray, tol: float = 1e-2) -> int:
    """The number of singular values of ``weights`` (T, r) above ``tol`` times the largest."""
    s = np.linalg.svd(np.asarray(weights, dtype=np.float64), compute_uv=False)
    if s.size == 0 or s[0] == 0 or not math.isfinite(float(s[0])):
        return 0
    return int(np.sum(s > tol * s[0]))
