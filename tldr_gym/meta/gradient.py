"""What the gradient-based learners (MAML, ANIL, CoDA) share: a NumPy predictor, batch sampling
and the guard that keeps test-time adaptation finite, each also for N tasks at once
(:class:`NetworkBatch`, :class:`BatchedAdaptationGuard`, :class:`BatchedAdaptation`: what the
learners' ``adapt_batch`` uses and returns)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from tldr_gym.meta.base import Predictor
from tldr_gym.meta.nets import NumpyMLP, _np_act, check_activation, n_layers
from tldr_gym.meta.validation import as_batch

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


# the guards' reasons to fall back, worded once for the per-task and the batched guard
def _fallback_message(method: str, why: str, prior_unusable: bool) -> str:
    keep = "returning the prior" if prior_unusable else "keeping the best finite parameters seen"
    return f"{method} adaptation: {why}; {keep}"


def _why_prior(loss: float) -> str:
    return f"the prior's support loss is {loss} (inputs or targets out of range)"


def _why_not_finite(loss: float, step: int, steps: int) -> str:
    return f"the support loss is {loss} at step {step} of {steps}"


def _why_diverged(loss: float, step: int, steps: int, prior_loss: float) -> str:
    return (
        f"the support loss diverged to {loss:.3g} at step {step} of {steps} "
        f"(the prior's: {prior_loss:.3g}; the step size is too large for this support set)"
    )


def _why_step(step: int, steps: int, what: str) -> str:
    return f"step {step + 1} of {steps} produced non-finite {what}"


def _why_ended_above(loss: float, prior_loss: float) -> str:
    return f"the support loss ended at {loss:.3g}, above the prior's {prior_loss:.3g}"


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
        warnings.warn(_fallback_message(self.method, why, self.prior_unusable), RuntimeWarning, stacklevel=4)

    def _prior(self, loss: float) -> bool:
        self.prior_loss = loss
        if not math.isfinite(loss):
            self.prior_unusable = True
            self._fall_back(_why_prior(loss))
            return False
        return True

    def before_step(self, step: int, loss: float, state: Any) -> bool:
        """Record ``state`` and its support ``loss`` before step ``step``; False: stop here."""
        if step == 0 and not self._prior(loss):
            return False
        if math.isfinite(loss) and loss < self.best_loss:
            self.best, self.best_loss = state, loss
        if not math.isfinite(loss):
            self._fall_back(_why_not_finite(loss, step, self.steps))
            return False
        assert self.prior_loss is not None  # set by _prior at step 0
        if loss > DIVERGENCE_FACTOR * self.prior_loss:
            self._fall_back(_why_diverged(loss, step, self.steps, self.prior_loss))
            return False
        return True

    def non_finite(self, step: int, what: str) -> None:
        """Step ``step`` produced non-finite ``what``."""
        self._fall_back(_why_step(step, self.steps, what))

    def final(self, loss: float, state: Any) -> None:
        """The support loss of the last state, after every step ran."""
        self.final_loss = loss
        if self.prior_loss is None:  # no steps: the last state is the prior
            if self._prior(loss):
                self.best, self.best_loss = state, loss
            return
        if not (math.isfinite(loss) and loss <= self.prior_loss):
            self._fall_back(_why_ended_above(loss, self.prior_loss))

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


# -- N tasks at once -------------------------------------------------------------------------------
def _as_float64(t: torch.Tensor | np.ndarray) -> np.ndarray:
    if isinstance(t, torch.Tensor):
        return t.detach().cpu().numpy().astype(np.float64)
    return np.asarray(t, np.float64)


class NetworkBatch:
    """``n`` networks of one architecture, one per task, evaluated in NumPy in one pass.

    The same maths as :class:`NetworkPredictor` (input standardisation, the layers, the output
    scale), each task with its own parameters: a layer's weight is either (n, in, out), one per
    task, or (in, out), shared by every task (ANIL's body), its bias (n, out) or (out,). Every
    product is a stack of the per-task products (``np.matmul`` over the task axis), so row ``b``
    gets what task ``rows[b]``'s :class:`NetworkPredictor` gives, bit for bit.
    """

    def __init__(
        self,
        weights: Sequence[np.ndarray],
        biases: Sequence[np.ndarray],
        activation: str,
        input_mean: np.ndarray,
        inv_std: np.ndarray,
        output_scale: float,
        n: int,
    ):
        self.n = int(n)
        self.weights = [np.ascontiguousarray(w, dtype=np.float64) for w in weights]
        self.biases = [np.ascontiguousarray(b, dtype=np.float64) for b in biases]
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            if w.ndim not in (2, 3) or (w.ndim == 3 and w.shape[0] != self.n) or b.ndim != w.ndim - 1:
                raise ValueError(
                    f"layer {i}: weight (n, in, out) or (in, out) with bias (n, out) or (out,) for n = {self.n}, "
                    f"got {w.shape} and {b.shape}"
                )
        self.activation = check_activation(activation)
        self._act = _np_act(activation)
        self.input_mean = np.asarray(input_mean, np.float64)
        self.inv_std = np.asarray(inv_std, np.float64)
        self.output_scale = float(output_scale)
        self._all = np.arange(self.n)

    @classmethod
    def of(
        cls, learner: Any, params: Mapping[str, torch.Tensor | np.ndarray], n: int, per_task: bool = False
    ) -> NetworkBatch:
        """The networks ``params`` (``layer{i}.weight`` (n, out, in) per task or (out, in) shared, as
        the learners store them) with ``learner``'s activation, standardisation and output scale;
        ``per_task``: every layer copied per task."""
        weights, biases = [], []
        for i in range(n_layers(params)):
            w, b = _as_float64(params[f"layer{i}.weight"]), _as_float64(params[f"layer{i}.bias"])
            w = np.swapaxes(w, -1, -2)
            if per_task and w.ndim == 2:
                w, b = np.broadcast_to(w, (n, *w.shape)), np.broadcast_to(b, (n, *b.shape))
            weights.append(w)
            biases.append(b)
        inv_std = 1.0 / _as_float64(learner.input_std)  # as NumpyMLP standardises
        activation = learner.config.activation
        return cls(weights, biases, activation, _as_float64(learner.input_mean), inv_std, learner.output_scale, n)

    @classmethod
    def tile(cls, predictor: NetworkPredictor, n: int) -> NetworkBatch:
        """``n`` copies of one :class:`NetworkPredictor` (a prior), every layer per task."""
        net = predictor.net
        return cls(
            [np.broadcast_to(w, (n, *w.shape)) for w in net.weights],
            [np.broadcast_to(b, (n, *b.shape)) for b in net.biases],
            net.activation,
            net.input_mean,
            net.inv_std,
            predictor.output_scale,
            n,
        )

    def predict(self, x: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Row ``b`` of ``x`` (B, d) through the network of task ``rows[b]`` (default: task ``b``): (B, m)."""
        rows = self._all if rows is None else np.asarray(rows)
        everyone = rows.shape == self._all.shape and np.array_equal(rows, self._all)
        h = ((x - self.input_mean) * self.inv_std)[:, None, :]
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            if w.ndim == 3 and not everyone:
                w, b = w[rows], b[rows]
            h = np.matmul(h, w) + (b[:, None, :] if b.ndim == 2 else b)
            if i < last:
                h = self._act(h)
        return h[:, 0, :] * self.output_scale

    def predict_sets(self, x: np.ndarray) -> np.ndarray:
        """Task ``i``'s own inputs ``x[i]`` (n, K, d) through its network: (n, K, m)."""
        h = (x - self.input_mean) * self.inv_std
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = np.matmul(h, w) + (b[:, None, :] if b.ndim == 2 else b)
            if i < last:
                h = self._act(h)
        return h * self.output_scale

    def support_mse(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(n,): each task's mean squared error on its support set ``x`` (n, K, d), ``y`` (n, K, m),
        inf where not finite (``GradientModel``'s acceptance test, per task)."""
        err = self.predict_sets(x) - y
        with np.errstate(all="ignore"):
            mse = np.mean((err**2).reshape(len(err), -1), axis=1)
        return np.where(np.isfinite(mse), mse, np.inf)

    def take(self, rows: np.ndarray) -> NetworkBatch:
        """The networks of tasks ``rows`` (shared layers stay shared)."""
        rows = np.asarray(rows)
        pick = lambda a, per_task: a[rows] if per_task else a
        return NetworkBatch(
            [pick(w, w.ndim == 3) for w in self.weights],
            [pick(b, b.ndim == 2) for b in self.biases],
            self.activation,
            self.input_mean,
            self.inv_std,
            self.output_scale,
            len(rows),
        )

    def put(self, rows: np.ndarray, other: NetworkBatch) -> None:
        """Tasks ``rows`` take ``other``'s networks (one per row; a shared layer of ``other`` goes to
        every row). A layer shared here stays shared: ``other``'s must equal it."""
        rows = np.asarray(rows)
        if len(rows) != other.n:
            raise ValueError(f"put needs one network per row: {len(rows)} rows, {other.n} networks")
        for mine, theirs, per_task_ndim in ((self.weights, other.weights, 3), (self.biases, other.biases, 2)):
            for i, (a, b) in enumerate(zip(mine, theirs)):
                if a.ndim == per_task_ndim:
                    a[rows] = b
                elif not np.array_equal(a, b):
                    raise ValueError(f"layer {i} is shared by every task here; it cannot take per-task values")


class BatchedAdaptationGuard:
    """:class:`AdaptationGuard` for ``n`` adaptations stepping together, its decisions as masks.

    Per task exactly what the per-task guard decides: a task whose loss or state goes non-finite,
    whose loss diverges above ``DIVERGENCE_FACTOR`` times its prior's, or whose last loss ends
    above its prior's falls back, with the same ``RuntimeWarning`` (one per task that fell back,
    its message also kept in :attr:`messages`), to its lowest-loss finite state, or to the prior
    when the prior's own loss is not finite; a task that fell back stops stepping, the others go
    on. States are dicts of stacked tensors (task along axis 0); the guard keeps the best rows.
    """

    def __init__(self, method: str, steps: int, initial: Mapping[str, torch.Tensor]):
        self.method, self.steps = method, steps
        self.initial = {k: v.clone() for k, v in initial.items()}
        n = next(iter(initial.values())).shape[0]
        self.n = n
        self.best = {k: v.clone() for k, v in initial.items()}
        self.best_loss = np.full(n, math.inf)
        self.prior_loss = np.full(n, math.nan)
        self.final_loss = np.full(n, math.nan)
        self.fell_back = np.zeros(n, dtype=bool)
        self.prior_unusable = np.zeros(n, dtype=bool)
        self.running = np.ones(n, dtype=bool)
        """the tasks still stepping"""
        self.messages: list[list[str]] = [[] for _ in range(n)]
        """per task, the warnings it raised"""

    def _fall_back(self, i: int, why: str) -> None:
        self.fell_back[i] = True
        self.running[i] = False
        message = _fallback_message(self.method, why, bool(self.prior_unusable[i]))
        self.messages[i].append(message)
        warnings.warn(message, RuntimeWarning, stacklevel=4)

    def _keep(self, idx: np.ndarray, better: np.ndarray, state: Mapping[str, torch.Tensor]) -> None:
        if better.any():
            rows = torch.from_numpy(idx[better])
            for k, v in state.items():
                self.best[k][rows] = v[torch.from_numpy(np.flatnonzero(better))]

    def before_step(
        self, step: int, idx: np.ndarray, loss: np.ndarray, state: Mapping[str, torch.Tensor]
    ) -> np.ndarray:
        """Record the states ``state`` (rows: tasks ``idx``) and their support ``loss`` before step
        ``step``; returns, over ``idx``, the tasks that step on."""
        loss = np.asarray(loss, dtype=np.float64)
        finite = np.isfinite(loss)
        go = np.ones(len(idx), dtype=bool)
        if step == 0:
            self.prior_loss[idx] = loss
            for j in np.flatnonzero(~finite):
                self.prior_unusable[idx[j]] = True
                self._fall_back(int(idx[j]), _why_prior(float(loss[j])))
            go &= finite
        better = go & finite & (loss < self.best_loss[idx])
        self._keep(idx, better, state)
        self.best_loss[idx[better]] = loss[better]
        for j in np.flatnonzero(go & ~finite):
            self._fall_back(int(idx[j]), _why_not_finite(float(loss[j]), step, self.steps))
        go &= finite
        prior = self.prior_loss[idx]
        with np.errstate(invalid="ignore"):
            diverged = go & (loss > DIVERGENCE_FACTOR * prior)
        for j in np.flatnonzero(diverged):
            self._fall_back(int(idx[j]), _why_diverged(float(loss[j]), step, self.steps, float(prior[j])))
        return go & ~diverged

    def non_finite(self, step: int, idx: np.ndarray, what: str) -> None:
        """Step ``step`` gave tasks ``idx`` non-finite ``what``."""
        for i in np.asarray(idx):
            self._fall_back(int(i), _why_step(step, self.steps, what))

    def final(self, idx: np.ndarray, loss: np.ndarray) -> None:
        """The support losses of tasks ``idx``'s last states, after every step ran."""
        loss = np.asarray(loss, dtype=np.float64)
        self.final_loss[idx] = loss
        if self.steps == 0:  # no steps: the last state is the prior
            self.prior_loss[idx] = loss
            finite = np.isfinite(loss)
            self.best_loss[idx[finite]] = loss[finite]
            for j in np.flatnonzero(~finite):
                self.prior_unusable[idx[j]] = True
                self._fall_back(int(idx[j]), _why_prior(float(loss[j])))
            return
        prior = self.prior_loss[idx]
        with np.errstate(invalid="ignore"):
            above = ~(np.isfinite(loss) & (loss <= prior))
        for j in np.flatnonzero(above):
            self._fall_back(int(idx[j]), _why_ended_above(float(loss[j]), float(prior[j])))

    def result(self, state: Mapping[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], np.ndarray]:
        """Per task the state to return and its support loss: ``state`` unless it fell back, then
        its best state, or the initial state (the prior) when the prior was unusable."""
        back = torch.from_numpy(self.fell_back)
        unusable = torch.from_numpy(self.prior_unusable)
        out = {}
        for k, v in state.items():
            shape = (-1,) + (1,) * (v.ndim - 1)
            chosen = torch.where(back.view(shape), self.best[k], v)
            out[k] = torch.where(unusable.view(shape), self.initial[k], chosen)
        loss = np.where(self.fell_back, self.best_loss, self.final_loss)
        return out, np.where(self.prior_unusable, self.prior_loss, loss)


@dataclass
class BatchedAdaptation:
    """What a learner's ``adapt_batch`` returns for ``n`` support sets: per task, what its
    ``adapt`` on that support set alone returns."""

    network: NetworkBatch
    """the adapted networks, task ``i``'s the one ``adapt`` would give for support set ``i``"""
    support_loss: np.ndarray
    """(n,): as :attr:`NetworkPredictor.support_loss`"""
    fell_back: np.ndarray
    """(n,) bool: as :attr:`NetworkPredictor.fell_back`"""
    messages: list[list[str]]
    """per task, the RuntimeWarnings its adaptation raised"""


def check_support_batch(xs: Any, ys: Any, input_dim: int, n_outputs: int) -> tuple[np.ndarray, np.ndarray]:
    """``xs`` as (n, K, input_dim) and ``ys`` as (n, K, n_outputs) float64, finite, K >= 1."""
    xs = np.asarray(xs, dtype=np.float64)
    ys = np.asarray(ys, dtype=np.float64)
    if xs.ndim != 3 or xs.shape[2] != input_dim or xs.shape[0] < 1 or xs.shape[1] < 1:
        raise ValueError(f"support sets: inputs must have shape (n >= 1, K >= 1, {input_dim}), got {xs.shape}")
    if ys.shape != (*xs.shape[:2], n_outputs):
        raise ValueError(f"support sets: targets must have shape {(*xs.shape[:2], n_outputs)}, got {ys.shape}")
    for name, a in (("inputs", xs), ("targets", ys)):
        bad = ~np.isfinite(a).all(axis=(1, 2))
        if bad.any():
            raise ValueError(f"support sets: the {name} of task {int(np.flatnonzero(bad)[0])} contain NaN or inf")
    return xs, ys
