"""MAML (second order) and ANIL (the head adapts, the body is shared), written with ``torch.func``.

Meta-training: each outer Adam step draws, per training task, a support set of ``train_shots``
points and a query set; ``inner_steps`` SGD steps on the support loss adapt the parameters
(``torch.func.grad``, batched over tasks with ``torch.func.vmap``); the outer loss is the query
loss of the adapted parameters, differentiated through the inner steps (second order unless
``first_order``). Adaptation at test time is ``adapt_steps`` (50, as in the paper) SGD steps,
guarded: a step to non-finite parameters, or a support loss diverging above the prior's, stops it
and the best parameters seen are kept (see :class:`~tldr_gym.meta.gradient.AdaptationGuard`).
:meth:`MAML.adapt_batch` adapts to ``n`` support sets at once (the SGD steps ``vmap``-ed over
the tasks), each task as :meth:`~tldr_gym.meta.base.MetaLearner.adapt` alone adapts it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.func import grad, grad_and_value, vmap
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
    gather_points,
    sample_batch,
)
from tldr_gym.meta.nets import (
    check_activation,
    init_mlp,
    layer_sizes,
    mlp_forward,
    n_layers,
    torch_dtype,
)
from tldr_gym.meta.registry import LearnerSpec, register_learner
from tldr_gym.meta.validation import check_field_types, check_positive, check_positive_int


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
        check_field_types(self)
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
        super().__init__(input_dim, n_outputs, config if config is not None else self._default_config())
        self._sizes = layer_sizes(self.input_dim, self.config.hidden, self.n_outputs)
        self._gen = torch.Generator().manual_seed(self.config.seed)
        self.params = init_mlp(self._sizes, self._gen, self._dtype)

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
    def _meta_train(
        self, tasks: list[TaskData], X: torch.Tensor, Y: torch.Tensor, M: torch.Tensor, progress: bool
    ) -> None:
        cfg = self.config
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

    # -- adaptation -------------------------------------------------------------------------------
    def _predictor(self, params, support_loss=None) -> NetworkPredictor:
        return NetworkPredictor.of(self, params, support_loss)

    def prior(self) -> NetworkPredictor:
        """The meta-initialisation."""
        return self._predictor(self.params)

    def _adapt(self, x: np.ndarray, y: np.ndarray, *, steps: int | None = None) -> NetworkPredictor:
        """``steps`` (default ``config.adapt_steps``) SGD steps from the meta-initialisation."""
        steps = self.config.adapt_steps if steps is None else check_positive_int("steps", steps, minimum=0)
        xt = torch.from_numpy(x).to(self._dtype)
        yt = torch.from_numpy(y / self.output_scale).to(self._dtype)
        names = self._adapted_names()
        adapted = {k: self.params[k].detach() for k in names}
        fixed = {k: v.detach() for k, v in self.params.items() if k not in adapted}
        guard = AdaptationGuard(self.name, steps)
        g_fn = grad_and_value(self._support_loss)
        lr = self.config.inner_lr
        with torch.no_grad():
            for step in range(steps):
                g, loss = g_fn(adapted, fixed, xt, yt)
                if not guard.before_step(step, float(loss), adapted):
                    break
                new = {k: adapted[k] - lr * g[k].detach() for k in adapted}
                if not all(bool(torch.all(torch.isfinite(v))) for v in new.values()):
                    guard.non_finite(step, "parameters")
                    break
                adapted = new
            else:
                guard.final(float(self._support_loss(adapted, fixed, xt, yt)), adapted)
        if guard.prior_unusable:
            return guard.mark(self.prior())
        best, loss = guard.result(adapted)
        return guard.mark(self._predictor({**fixed, **best}, loss))

    def adapt_batch(self, xs: np.ndarray, ys: np.ndarray, *, steps: int | None = None) -> BatchedAdaptation:
        """:meth:`~tldr_gym.meta.base.MetaLearner.adapt` for ``n`` support sets at once: ``xs``
        (n, K, d), ``ys`` (n, K, m).

        The SGD steps of every task still stepping are one ``torch.func.vmap`` of
        ``grad_and_value`` over the tasks; the guard decides per task
        (:class:`~tldr_gym.meta.gradient.BatchedAdaptationGuard`). Task ``i`` gets the
        parameters, support loss, fallback and warning that ``adapt(xs[i], ys[i])`` gives (the
        same float operations, up to the rounding of the batched products: bit for bit on the
        arm's and the acrobot's support sets).
        """
        steps = self.config.adapt_steps if steps is None else check_positive_int("steps", steps, minimum=0)
        xs, ys = check_support_batch(xs, ys, self.input_dim, self.n_outputs)
        n = xs.shape[0]
        xt = torch.from_numpy(xs).to(self._dtype)
        yt = torch.from_numpy(ys / self.output_scale).to(self._dtype)
        names = self._adapted_names()
        fixed = {k: v.detach() for k, v in self.params.items() if k not in names}
        state = {k: self.params[k].detach().expand(n, *self.params[k].shape).clone() for k in names}
        guard = BatchedAdaptationGuard(self.name, steps, state)
        g_fn = vmap(grad_and_value(self._support_loss), in_dims=(0, None, 0, 0))
        lr = self.config.inner_lr
        with torch.no_grad():
            for step in range(steps):
                idx = np.flatnonzero(guard.running)
                if not idx.size:
                    break
                rows = torch.from_numpy(idx)
                current = {k: v[rows] for k, v in state.items()}
                g, loss = g_fn(current, fixed, xt[rows], yt[rows])
                go = guard.before_step(step, idx, loss.to(torch.float64).numpy(), current)
                new = {k: current[k] - lr * g[k] for k in current}
                finite = np.ones(len(idx), dtype=bool)
                for v in new.values():
                    finite &= torch.isfinite(v.reshape(len(idx), -1)).all(dim=1).numpy()
                guard.non_finite(step, idx[go & ~finite], "parameters")
                keep = torch.from_numpy(np.flatnonzero(go & finite))
                for k, v in new.items():
                    state[k][rows[keep]] = v[keep]
            done = np.flatnonzero(guard.running)  # every step ran
            if done.size:
                rows = torch.from_numpy(done)
                loss_fn = vmap(self._support_loss, in_dims=(0, None, 0, 0))
                last = loss_fn({k: v[rows] for k, v in state.items()}, fixed, xt[rows], yt[rows])
                guard.final(done, last.to(torch.float64).numpy())
        params, support_loss = guard.result(state)
        return BatchedAdaptation(
            NetworkBatch.of(self, {**fixed, **params}, n), support_loss, guard.fell_back.copy(), guard.messages
        )

    # -- checkpoints -----------------------------------------------------------------------------
    def _checkpoint_tensors(self) -> dict[str, torch.Tensor]:
        return {f"net.{k}": v for k, v in self.params.items()}

    @classmethod
    def _expected_tensors(
        cls, input_dim: int, n_outputs: int, config: Any, header: dict[str, Any], shapes: Mapping[str, tuple[int, ...]]
    ) -> dict[str, tuple[int, ...]]:
        sizes = layer_sizes(input_dim, config.hidden, n_outputs)
        out: dict[str, tuple[int, ...]] = {}
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            out[f"net.layer{i}.weight"], out[f"net.layer{i}.bias"] = (b, a), (b,)
        return out

    def _restore(self, header: dict[str, Any], tensors: dict[str, torch.Tensor], where: str) -> None:
        expected = {f"net.{k}": tuple(v.shape) for k, v in self.params.items()}
        expect_shapes(tensors, expected, where)
        self.params = {k[4:]: v.to(self._dtype) for k, v in tensors.items() if k.startswith("net.")}


class ANIL(MAML):
    """Almost no inner loop: MAML whose inner loop adapts the last layer only."""

    name = "anil"

    def __init__(self, input_dim: int, n_outputs: int, config: MAMLConfig | None = None):
        config = config if config is not None else MAMLConfig(head_only=True)
        if not config.head_only:
            raise ValueError("ANIL adapts the head only: its config needs head_only=True")
        super().__init__(input_dim, n_outputs, config)


#: Second order and some 20x slower per step than TLDR, MAML and ANIL train for 2000 outer steps
#: on the paper's systems; a learner of every method gets the same network as TLDR there.
_PAPER: dict[str, dict[str, Any]] = {
    "dipole": {"steps": 2000},
    "pendulum": {"steps": 2000, "hidden": (16, 16)},
    "acrobot": {"steps": 2000, "hidden": (32, 32)},
    "arm": {"steps": 2000, "hidden": (32, 32)},
    # the control benchmark's envs (tldr-gym benchmark)
    "tldr_gym/Pendulum-v0": {"hidden": (32, 32), "seed": 0, "steps": 200},
    "tldr_gym/TwoLinkArm-v0": {"hidden": (64, 64), "seed": 0, "steps": 300},
    "tldr_gym/Acrobot-v0": {"hidden": (64, 64), "seed": 0, "steps": 300},
}

register_learner(
    LearnerSpec(
        name="maml",
        config_cls=MAMLConfig,
        learner_cls=MAML,
        rank_field=None,
        description="model-agnostic meta-learning (second order), SGD steps at adaptation",
        presets={k: {"rank": None, "config": dict(v)} for k, v in _PAPER.items()},
    )
)
register_learner(
    LearnerSpec(
        name="anil",
        config_cls=MAMLConfig,
        learner_cls=ANIL,
        rank_field=None,
        config_defaults={"head_only": True},
        description="almost no inner loop: MAML adapting the last layer only",
        presets={
            k: {"rank": None, "config": {**v, **({"head_only": True} if k.startswith("tldr_gym/") else {})}}
            for k, v in _PAPER.items()
        },
    )
)
