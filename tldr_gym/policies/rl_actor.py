"""The RL baselines' deterministic action in float64 NumPy: one arithmetic for one episode and a batch.

A stable-baselines3 policy acts through torch in float32, where a batch of rows rounds differently
from one row (the matrix product's kernel depends on the batch), so the batched benchmark used to
predict episode by episode to stay equal to the episodes run alone. :class:`NumpyActor` holds a
frozen float64 copy of the actor (PPO: the policy MLP and the action head, the Gaussian's mean;
SAC: the actor's MLP and ``mu``, squashed by ``tanh`` and unscaled to the action space, as
stable-baselines3's ``predict(deterministic=True)`` does) and runs it in one compiled kernel over
the rows. Each row's sums run in one fixed order whatever the batch (no fast-math: nothing is
reassociated or fused by the compiler), so a row of a batch is bit for bit the row alone, by
construction; the kernel vectorises across the rows instead.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from tldr_gym.compiled import notice_compilation

notice_compilation()  # a line on stderr when this kernel compiles (Numba's cache is cold)

#: the activations of stable-baselines3's MLPs this copy runs (PPO's default Tanh, SAC's ReLU)
ACTIVATIONS = ("Tanh", "ReLU")


def _linears(sequential: Any) -> tuple[list[Any], str | None]:
    """The Linear layers of an MLP ``nn.Sequential`` (Linear, activation, ...) and the one
    activation between them (None for no hidden layer)."""
    import torch.nn as nn

    linears, activations = [], set()
    for module in sequential:
        if isinstance(module, nn.Linear):
            linears.append(module)
        elif type(module).__name__ in ACTIVATIONS:
            activations.add(type(module).__name__)
        else:
            raise ValueError(f"cannot copy an MLP layer {type(module).__name__}; supported: Linear, {ACTIVATIONS}")
    if len(activations) > 1:
        raise ValueError(f"the MLP mixes activations {sorted(activations)}; one is supported")
    return linears, activations.pop() if activations else None


class NumpyActor:
    """The deterministic action of a stable-baselines3 PPO or SAC policy (an algorithm or its
    ``policy``), for features ``(n, obs_dim)``: ``predict(features)`` gives ``(n, action_dim)``."""

    def __init__(self, model: Any):
        from stable_baselines3.common.policies import ActorCriticPolicy
        from stable_baselines3.sac.policies import SACPolicy

        policy = getattr(model, "policy", model)
        if isinstance(policy, ActorCriticPolicy):
            hidden, activation = _linears(policy.mlp_extractor.policy_net)
            head = policy.action_net
            extractor = policy.pi_features_extractor
            self.squash = False
        elif isinstance(policy, SACPolicy):
            if policy.actor.use_sde:
                raise ValueError("a SAC actor with state-dependent exploration (use_sde) is not supported")
            hidden, activation = _linears(policy.actor.latent_pi)
            head = policy.actor.mu
            extractor = policy.actor.features_extractor
            self.squash = True
        else:
            raise ValueError(f"expected a stable-baselines3 PPO or SAC policy, got {type(policy).__name__}")
        if type(extractor).__name__ != "FlattenExtractor":
            raise ValueError(
                f"cannot copy a {type(extractor).__name__}; a flat observation (FlattenExtractor) is supported"
            )
        layers = [*hidden, head]
        as64 = lambda t: t.detach().cpu().numpy().astype(np.float64)
        parts, layout, offset = [], [], 0
        for layer in layers:
            w, b = as64(layer.weight), as64(layer.bias)  # (outputs, inputs), (outputs,)
            layout.append((w.shape[0], w.shape[1], offset))
            parts += [w.ravel(), b]
            offset += w.size + b.size
        self._packed = np.concatenate(parts)
        self._layout = np.array(layout, dtype=np.int64)
        self._relu = activation == "ReLU"
        self.obs_dim = int(layout[0][1])
        self.action_dim = int(layout[-1][0])
        self.width = int(max(max(n_out, n_in) for n_out, n_in, _ in layout))
        space = policy.action_space
        self.low = np.asarray(space.low, dtype=np.float64)
        self.high = np.asarray(space.high, dtype=np.float64)

    def predict(self, features: np.ndarray) -> np.ndarray:
        """The actions ``(n, action_dim)`` for features ``(n, obs_dim)`` (converted to float64)."""
        x = np.ascontiguousarray(features, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.obs_dim:
            raise ValueError(f"features must have shape (n, {self.obs_dim}), got {x.shape}")
        out = np.empty((x.shape[0], self.action_dim))
        _rows_forward(np.ascontiguousarray(x.T), self._packed, self._layout, self._relu, self.width, out)
        if self.squash:  # SAC: tanh, then the action space's scale (stable-baselines3's unscale_action)
            return self.low + 0.5 * (np.tanh(out) + 1.0) * (self.high - self.low)
        return np.minimum(np.maximum(out, self.low), self.high)  # PPO: the mean, clipped to the space


@njit(cache=True, error_model="numpy")
def _rows_forward(x_t: Any, packed: Any, layout: Any, relu: bool, width: int, out: Any) -> None:
    """The MLP of ``packed``/``layout`` on every column of ``x_t`` (inputs, n), into ``out`` (n,
    outputs). For each row, output ``j`` of a layer sums ``h_i w_ji`` in four interleaved partial
    sums (``i`` mod 4, each in order), then ``((s_0 + s_1) + (s_2 + s_3)) + b_j``: the same order
    for every row whatever ``n`` (four independent chains keep one row fast), and the innermost
    loop runs over the rows, so it vectorises without reordering any row's sum."""
    n = x_t.shape[1]
    if n == 1:
        _row_forward(x_t[:, 0], packed, layout, relu, width, out[0])
        return
    h = np.empty((width, n))
    g = np.empty((width, n))
    for i in range(x_t.shape[0]):
        for r in range(n):
            h[i, r] = x_t[i, r]
    last = layout.shape[0] - 1
    acc = np.empty((4, n))
    for layer in range(last + 1):
        n_out, n_in, offset = layout[layer, 0], layout[layer, 1], layout[layer, 2]
        bias = offset + n_out * n_in
        for j in range(n_out):
            acc[:, :] = 0.0
            row = offset + j * n_in
            for i in range(n_in):
                w = packed[row + i]
                k = i & 3
                for r in range(n):
                    acc[k, r] += h[i, r] * w
            b = packed[bias + j]
            for r in range(n):
                z = ((acc[0, r] + acc[1, r]) + (acc[2, r] + acc[3, r])) + b
                if layer == last:
                    out[r, j] = z
                elif relu:
                    g[j, r] = z if z > 0.0 or z != z else 0.0  # torch's relu: NaN stays NaN
                else:
                    g[j, r] = math.tanh(z)
        if layer < last:
            h, g = g, h


@njit(cache=True, error_model="numpy")
def _row_forward(x: Any, packed: Any, layout: Any, relu: bool, width: int, out: Any) -> None:
    """:func:`_rows_forward` for one row, in scalars: the same four partial sums in the same order
    (so the same bits), as four independent chains the processor overlaps."""
    h = np.empty(width)
    g = np.empty(width)
    h[: x.shape[0]] = x
    last = layout.shape[0] - 1
    for layer in range(last + 1):
        n_out, n_in, offset = layout[layer, 0], layout[layer, 1], layout[layer, 2]
        bias = offset + n_out * n_in
        full = n_in - n_in % 4
        for j in range(n_out):
            row = offset + j * n_in
            s0 = s1 = s2 = s3 = 0.0
            for i in range(0, full, 4):
                s0 += h[i] * packed[row + i]
                s1 += h[i + 1] * packed[row + i + 1]
                s2 += h[i + 2] * packed[row + i + 2]
                s3 += h[i + 3] * packed[row + i + 3]
            if full < n_in:
                s0 += h[full] * packed[row + full]
            if full + 1 < n_in:
                s1 += h[full + 1] * packed[row + full + 1]
            if full + 2 < n_in:
                s2 += h[full + 2] * packed[row + full + 2]
            z = ((s0 + s1) + (s2 + s3)) + packed[bias + j]
            if layer == last:
                out[j] = z
            elif relu:
                g[j] = z if z > 0.0 or z != z else 0.0
            else:
                g[j] = math.tanh(z)
        if layer < last:
            h, g = g, h
