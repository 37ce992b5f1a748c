"""CoDA: context-informed dynamics adaptation, ``theta_t = theta + Theta xi_t``.

The hypernetwork is, as in its authors' code, one bias-free linear map ``Theta`` from a context
``xi_t`` of dimension ``context_dim`` (here r, the rank) to the network's parameters. Meta-training
is Adam jointly over ``theta``, ``Theta`` and one context per training task, with the authors'
penalties: ``lambda_context * |xi_t|^2`` on the contexts and ``lambda_hyper * |Theta|^2`` (plus an
optional group norm ``lambda_hyper_group * sum_j |Theta_j|``, one group per network parameter) on
the hypernetwork. Adaptation fits a new context by ``adapt_steps`` Adam steps, from the mean
training context, with ``theta`` and ``Theta`` frozen, guarded as MAML's (non-finite or diverging
losses keep the best context seen; a non-finite prior loss returns the prior).
:meth:`CoDA.adapt_batch` fits ``n`` contexts at once, each as ``adapt`` alone fits it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.func import grad_and_value
from tqdm.auto import tqdm

from tldr_gym.meta.base import MetaLearner, TaskData
from tldr_gym.meta.checkpoints import expect_shapes
from tldr_gym.meta.gradient import (
    AdaptationGuard,
    BatchedAdaptation,
    BatchedAdaptationGuard,
    NetworkBatch,
    NetworkPredictor,
    check_support_batch,
)
from tldr_gym.meta.nets import check_activation, init_mlp, layer_sizes, torch_dtype
from tldr_gym.meta.registry import LearnerSpec, register_learner
from tldr_gym.meta.tasks import experiment_system
from tldr_gym.meta.validation import check_field_types, check_positive, check_positive_int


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
        check_field_types(self)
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


#: torch.optim.Adam's defaults, which adaptation uses (betas, eps; no weight decay, no amsgrad)
ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8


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
        super().__init__(input_dim, n_outputs, config if config is not None else CoDAConfig())
        self._sizes = layer_sizes(self.input_dim, self.config.hidden, self.n_outputs)
        self._shapes = [((b, a), (b,)) for a, b in zip(self._sizes[:-1], self._sizes[1:])]
        self.n_params = sum(a * b + b for a, b in zip(self._sizes[:-1], self._sizes[1:]))
        self._init(torch.Generator().manual_seed(self.config.seed))
        self.contexts = torch.zeros(0, self.config.context_dim, dtype=self._dtype)
        """the training tasks' contexts (T, r)"""

    @property
    def rank(self) -> int:
        """The context dimension."""
        return self.config.context_dim

    def _init(self, gen: torch.Generator) -> None:
        params = init_mlp(self._sizes, gen, self._dtype)
        self.theta = torch.cat([v.reshape(-1) for k in sorted(params, key=_layer_key) for v in [params[k]]])
        r = self.config.context_dim
        bound = 1.0 / np.sqrt(r)
        self.hyper = ((torch.rand(self.n_params, r, generator=gen, dtype=torch.float64) * 2 - 1) * 0.1 * bound).to(
            self._dtype
        )
        self._gen = gen

    def _layers(self, flat: torch.Tensor):
        """Split flat parameters (T, P) into [(W (T, out, in), b (T, out))]."""
        out, i = [], 0
        T = flat.shape[0]
        for ws, bs in self._shapes:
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
        return _batched_forward(
            self._layers(self._task_params(xi)), X, self.config.activation, self.input_mean, self.input_std
        )

    def _penalty(self, xi: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        pen = cfg.lambda_context * (xi**2).sum(-1).mean() + cfg.lambda_hyper * (self.hyper**2).sum()
        if cfg.lambda_hyper_group > 0:
            pen = pen + cfg.lambda_hyper_group * self.hyper.norm(dim=1).sum()
        return pen

    # -- meta-training ----------------------------------------------------------------------------
    def _meta_train(
        self, tasks: list[TaskData], X: torch.Tensor, Y: torch.Tensor, M: torch.Tensor, progress: bool
    ) -> None:
        cfg = self.config
        X, Y, M = X.to(self._dtype), (Y / self.output_scale).to(self._dtype), M.to(self._dtype)
        self._init(torch.Generator().manual_seed(cfg.seed))
        xi = torch.zeros(len(tasks), cfg.context_dim, dtype=self._dtype, requires_grad=True)
        self.theta.requires_grad_(True)
        self.hyper.requires_grad_(True)
        opt = torch.optim.Adam([self.theta, self.hyper, xi], lr=cfg.lr)
        denom = M.sum() * self.n_outputs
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

    # -- adaptation -------------------------------------------------------------------------------
    def _mean_context(self) -> torch.Tensor:
        if self.contexts.shape[0] == 0:
            return torch.zeros(self.config.context_dim, dtype=self._dtype)
        return self.contexts.mean(0)

    def _predictor(self, xi: torch.Tensor, support_loss=None) -> NetworkPredictor:
        params = self._params_dict(self._task_params(xi[None].detach())[0])
        return NetworkPredictor.of(self, params, support_loss)

    def prior(self) -> NetworkPredictor:
        """The network at the mean training context."""
        return self._predictor(self._mean_context())

    def _adapt(self, x: np.ndarray, y: np.ndarray, *, steps: int | None = None) -> NetworkPredictor:
        """``steps`` (default ``config.adapt_steps``) Adam steps on the context alone."""
        cfg = self.config
        steps = cfg.adapt_steps if steps is None else check_positive_int("steps", steps, minimum=0)
        xt = torch.from_numpy(x).to(self._dtype)[None]
        yt = torch.from_numpy(y / self.output_scale).to(self._dtype)[None]
        xi = self._mean_context()[None].clone().requires_grad_(True)
        opt = torch.optim.Adam([xi], lr=cfg.adapt_lr)
        guard = AdaptationGuard(self.name, steps)
        for step in range(steps):
            opt.zero_grad(set_to_none=True)
            mse = ((self._predict_norm(xi, xt) - yt) ** 2).mean()
            loss = mse + cfg.lambda_context * (xi**2).sum()
            if not guard.before_step(step, float(mse.detach()), xi.detach().clone()):
                break
            loss.backward()
            opt.step()
            if not bool(torch.all(torch.isfinite(xi))):
                guard.non_finite(step, "context")
                break
        else:
            with torch.no_grad():
                guard.final(float(((self._predict_norm(xi, xt) - yt) ** 2).mean()), xi.detach().clone())
        if guard.prior_unusable:
            return guard.mark(self.prior())
        best, loss = guard.result(xi.detach())
        return guard.mark(self._predictor(best[0], loss))

    def _task_params_batch(self, xi: torch.Tensor) -> torch.Tensor:
        """:meth:`_task_params` for contexts (n, r), task by task: one (1, r) x (r, P) product per
        task, which rounds as the per-task product does (a single (n, r) x (r, P) product does not)."""
        return self.theta + torch.bmm(xi[:, None, :], self.hyper.T.expand(xi.shape[0], -1, -1))[:, 0]

    def _support_mse_batch(self, xi: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """(n,): each task's support MSE (normalised units) at its context."""
        cfg = self.config
        pred = _batched_forward(
            self._layers(self._task_params_batch(xi)), x, cfg.activation, self.input_mean, self.input_std
        )
        return ((pred - y) ** 2).mean(dim=(1, 2))

    def adapt_batch(self, xs: np.ndarray, ys: np.ndarray, *, steps: int | None = None) -> BatchedAdaptation:
        """:meth:`~tldr_gym.meta.base.MetaLearner.adapt` for ``n`` support sets at once: ``xs``
        (n, K, d), ``ys`` (n, K, m).

        The contexts of every task still stepping move together: one gradient of the sum of the
        tasks' losses (``torch.func.grad_and_value``; task ``i``'s loss depends on its context
        alone, so row ``i`` is its own gradient), then Adam's update written out with
        torch.optim.Adam's operations and defaults, row by row the same floats. The guard decides
        per task (:class:`~tldr_gym.meta.gradient.BatchedAdaptationGuard`). Task ``i`` gets
        the network, support loss, fallback and warning that ``adapt(xs[i], ys[i])`` gives.
        """
        cfg = self.config
        steps = cfg.adapt_steps if steps is None else check_positive_int("steps", steps, minimum=0)
        xs, ys = check_support_batch(xs, ys, self.input_dim, self.n_outputs)
        n = xs.shape[0]
        xt = torch.from_numpy(xs).to(self._dtype)
        yt = torch.from_numpy(ys / self.output_scale).to(self._dtype)
        xi = self._mean_context().expand(n, -1).clone()
        exp_avg, exp_avg_sq = torch.zeros_like(xi), torch.zeros_like(xi)
        beta1, beta2 = ADAM_BETAS
        guard = BatchedAdaptationGuard(self.name, steps, {"xi": xi})

        def total_loss(contexts, x, y):
            mse = self._support_mse_batch(contexts, x, y)
            return (mse + cfg.lambda_context * (contexts**2).sum(-1)).sum(), mse

        g_fn = grad_and_value(total_loss, has_aux=True)
        for step in range(steps):
            idx = np.flatnonzero(guard.running)
            if not idx.size:
                break
            rows = torch.from_numpy(idx)
            current = xi[rows]
            g, (_, mse) = g_fn(current, xt[rows], yt[rows])
            go = guard.before_step(step, idx, mse.detach().to(torch.float64).numpy(), {"xi": current})
            at = torch.from_numpy(np.flatnonzero(go))
            rows, g = rows[at], g[at].detach()
            # torch.optim.Adam's single-tensor step, operation for operation
            m = exp_avg[rows].lerp(g, 1 - beta1)
            v = (exp_avg_sq[rows] * beta2).addcmul(g, g, value=1 - beta2)
            t = float(step + 1)
            denom = (v.sqrt() / (1 - beta2**t) ** 0.5).add(ADAM_EPS)
            new = current[at].addcdiv(m, denom, value=-(cfg.adapt_lr / (1 - beta1**t)))
            exp_avg[rows], exp_avg_sq[rows], xi[rows] = m, v, new
            finite = torch.isfinite(new).all(dim=1).numpy()
            guard.non_finite(step, idx[go][~finite], "context")
        done = np.flatnonzero(guard.running)  # every step ran
        if done.size:
            rows = torch.from_numpy(done)
            with torch.no_grad():
                last = self._support_mse_batch(xi[rows], xt[rows], yt[rows])
            guard.final(done, last.to(torch.float64).numpy())
        best, support_loss = guard.result({"xi": xi})
        with torch.no_grad():
            flat = self._task_params_batch(best["xi"])
        params = {
            name: t
            for li, (w, b) in enumerate(self._layers(flat))
            for name, t in ((f"layer{li}.weight", w), (f"layer{li}.bias", b))
        }
        return BatchedAdaptation(NetworkBatch.of(self, params, n), support_loss, guard.fell_back.copy(), guard.messages)

    # -- checkpoints -----------------------------------------------------------------------------
    def _checkpoint_tensors(self) -> dict[str, torch.Tensor]:
        return {"theta": self.theta, "hyper": self.hyper, "contexts": self.contexts}

    @classmethod
    def _expected_tensors(
        cls, input_dim: int, n_outputs: int, config: Any, header: dict[str, Any], shapes: Mapping[str, tuple[int, ...]]
    ) -> dict[str, tuple[int, ...]]:
        sizes = layer_sizes(input_dim, config.hidden, n_outputs)
        n, r = sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:])), config.context_dim
        T = shapes["contexts"][0] if len(shapes.get("contexts", ())) == 2 else 0
        return {"theta": (n,), "hyper": (n, r), "contexts": (T, r)}

    def _restore(self, header: dict[str, Any], tensors: dict[str, torch.Tensor], where: str) -> None:
        shapes = {k: tuple(v.shape) for k, v in tensors.items()}
        expect_shapes(
            tensors, self._expected_tensors(self.input_dim, self.n_outputs, self.config, header, shapes), where
        )
        self.theta = tensors["theta"].to(self._dtype)
        self.hyper = tensors["hyper"].to(self._dtype)
        self.contexts = tensors["contexts"].to(self._dtype)


def _layer_key(name: str) -> tuple[int, int]:
    layer, kind = name[5:].split(".")
    return int(layer), 0 if kind == "weight" else 1


def _paper(system: str, config: dict[str, Any]) -> dict[str, Any]:
    return {"rank": experiment_system(system).rank, "config": config}


_BENCH_CHAIN = {"rank": 7, "config": {"hidden": (64, 64), "seed": 0, "steps": 1500}}

register_learner(
    LearnerSpec(
        name="coda",
        config_cls=CoDAConfig,
        learner_cls=CoDA,
        rank_field="context_dim",
        description="context-informed dynamics adaptation: parameters theta + Theta xi, "
        "the context fitted at adaptation",
        presets={
            # the paper's systems, context dimension = the paper's rank; 15000 Adam steps where TLDR
            # refines with L-BFGS: about TLDR's training time
            "dipole": _paper("dipole", {"steps": 15000}),
            "pendulum": _paper("pendulum", {"hidden": (16, 16)}),
            "acrobot": _paper("acrobot", {"steps": 15000, "hidden": (32, 32)}),
            "arm": _paper("arm", {"hidden": (32, 32)}),
            # the control benchmark's envs (tldr-gym benchmark): the env's true rank
            "tldr_gym/Pendulum-v0": {"rank": 3, "config": {"hidden": (32, 32), "seed": 0, "steps": 1000}},
            "tldr_gym/TwoLinkArm-v0": _BENCH_CHAIN,
            "tldr_gym/Acrobot-v0": _BENCH_CHAIN,
        },
    )
)
