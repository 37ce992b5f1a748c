"""TLDR's feature network: ``V(x; theta)`` as the columns of one MLP's output.

The network maps the (standardised) unstructured inputs ``s`` to ``blocks * m * c`` outputs,
``c = r (+ 1 with the task-affine bias column)``. Without structured inputs those are the
columns of ``V`` directly; with ``k`` acceleration inputs ``a``, ``V = G_0(s) + sum_j a_j G_j(s)``;
with ``l`` velocity inputs ``v`` (right before the accelerations) also ``+ sum_j v_j D_j(s) +
sum_{j<=k} v_j v_k C_jk(s)``. Every block is an ``(m, c)`` slab of the output multiplied by one
monomial of the structured inputs, ordered ``1, a_1..a_k, v_1..v_l, v_1 v_1, v_1 v_2, .., v_l v_l``.
The same maths runs in torch (training) and NumPy (adaptation, control loops).
"""

from __future__ import annotations

import numpy as np
import torch

from tldr_gym.meta.nets import NumpyMLP, init_mlp, layer_sizes, mlp_hidden, mlp_hidden_t, torch_activation
from tldr_gym.meta.tldr.config import TLDRConfig


class FeatureNetwork:
    """The parameters of ``V(x; theta)``, its torch and NumPy columns and its rank truncation.

    The owning learner passes its input standardisation and output scale with
    :meth:`set_normalisation` (the columns are ``output_scale`` times the network's output).
    """

    def __init__(self, input_dim: int, n_outputs: int, config: TLDRConfig, dtype: torch.dtype):
        self.input_dim, self.n_outputs = input_dim, n_outputs
        self.config = config
        self.dtype = dtype
        self.rank = config.max_rank if config.rank == "auto" else int(config.rank)
        self.params: dict[str, torch.Tensor] = {}
        self.input_mean = torch.zeros(input_dim, dtype=dtype)
        self.input_std = torch.ones(input_dim, dtype=dtype)
        self.output_scale = 1.0
        self._np: NumpyMLP | None = None
        self._np_accel: tuple[np.ndarray, np.ndarray] | None = None
        self._np_order: tuple[np.ndarray, np.ndarray] | None = None

    def set_normalisation(self, input_mean: torch.Tensor, input_std: torch.Tensor, output_scale: float) -> None:
        self.input_mean, self.input_std, self.output_scale = input_mean, input_std, output_scale
        self.invalidate()

    def invalidate(self) -> None:
        """Drop the NumPy copy (after the parameters or the normalisation change)."""
        self._np = None

    # -- layout ------------------------------------------------------------------------------------
    def n_columns(self, rank: int | None = None) -> int:
        return (self.rank if rank is None else rank) + (1 if self.config.affine else 0)

    @property
    def blocks(self) -> int:
        """Output blocks of the network: ``G_0``, one ``G_j`` per acceleration input, one ``D_j`` per
        velocity input and one ``C_jk`` per pair ``j <= k`` of velocity inputs."""
        k = self.config.velocity_inputs
        return 1 + self.config.acceleration_inputs + k + k * (k + 1) // 2

    @property
    def structured_inputs(self) -> int:
        """The trailing inputs the columns are polynomials in: velocities, then accelerations."""
        return self.config.acceleration_inputs + self.config.velocity_inputs

    @property
    def net_inputs(self) -> int:
        return self.input_dim - self.structured_inputs

    def layer_sizes(self, rank: int) -> list[int]:
        return layer_sizes(self.net_inputs, self.config.hidden, self.blocks * self.n_outputs * self.n_columns(rank))

    def last_layer(self) -> int:
        return max(int(n[5:].split(".")[0]) for n in self.params if n.endswith(".weight"))

    def reset(self, rank: int) -> torch.Generator:
        """Fresh parameters of rank ``rank`` from ``seed``; returns the generator for further draws."""
        gen = torch.Generator().manual_seed(self.config.seed)
        self.rank = rank
        self.params = init_mlp(self.layer_sizes(rank), gen, self.dtype)
        self.invalidate()
        return gen

    # -- columns -----------------------------------------------------------------------------------
    def monomials(self, structured, axis: int = -1):
        """The monomials (all but the constant 1) that multiply blocks ``1..blocks-1``, from the
        standardised structured inputs ``(v, a)`` along ``axis`` (-1 or 0): ``a``, then ``v``, then
        the products ``v_j v_k`` (``j <= k``). Works on torch tensors and NumPy arrays alike."""
        kv = self.config.velocity_inputs
        if kv == 0:
            return structured
        ka = self.config.acceleration_inputs
        order = list(range(kv, kv + ka)) + list(range(kv))
        first = [j for j in range(kv) for _ in range(j, kv)]
        second = [k for j in range(kv) for k in range(j, kv)]
        if isinstance(structured, torch.Tensor):
            if axis == 0:
                return torch.cat([structured[order], structured[first] * structured[second]], dim=0)
            return torch.cat([structured[..., order], structured[..., first] * structured[..., second]], dim=-1)
        if axis == 0:
            return np.concatenate([structured[order], structured[first] * structured[second]], axis=0)
        return np.concatenate([structured[..., order], structured[..., first] * structured[..., second]], axis=-1)

    def combine(self, out, structured):
        """``G_0 + sum_b mono_b G_b`` from the network's output (..., blocks * w) and the
        standardised structured inputs (..., k) (:meth:`monomials`): (..., w). Works on torch
        tensors and NumPy arrays alike; :meth:`columns_t` is the same sum features-major."""
        if self.structured_inputs == 0:
            return out
        out = out.reshape(*out.shape[:-1], self.blocks, -1)
        mono = self.monomials(structured)
        return out[..., 0, :] + (mono[..., :, None] * out[..., 1:, :]).sum(-2)

    def torch_columns(self, x: torch.Tensor) -> torch.Tensor:
        """The columns (..., m, c) of ``V`` (and the bias) at raw inputs ``x`` (..., d), in torch."""
        lead, d = x.shape[:-1], self.net_inputs
        xn = ((x - self.input_mean) / self.input_std).reshape(-1, x.shape[-1])
        out = self.combine(mlp_hidden(self.params, xn[:, :d], self.config.activation), xn[:, d:])
        return self.output_scale * out.reshape(*lead, self.n_outputs, self.n_columns())

    def columns_t(self, Xt: torch.Tensor) -> torch.Tensor:
        """The network's feature columns over ``output_scale``, features-major: (m c, n) from
        standardised inputs (d, n)."""
        d, k = self.net_inputs, self.structured_inputs
        out = mlp_hidden_t(self.params, Xt[:d], self.config.activation)
        if k == 0:
            return out
        out = out.reshape(self.blocks, -1, out.shape[-1])
        return out[0] + (self.monomials(Xt[d:], axis=0)[:, None, :] * out[1:]).sum(0)

    def head_design(self, Xt: torch.Tensor) -> torch.Tensor:
        """The design matrix of the last layer, (P, n) in float64 from standardised inputs (d, n):
        every block's monomial (the constant first) times every last hidden feature (the constant
        first), ``P = blocks * (1 + hidden[-1])``: the network's columns are linear in it (see
        :meth:`set_head`)."""
        act = torch_activation(self.config.activation)
        last = self.last_layer()
        h = Xt[: self.net_inputs]
        for i in range(last):
            h = act(torch.addmm(self.params[f"layer{i}.bias"][:, None], self.params[f"layer{i}.weight"], h))
        ones = torch.ones(1, h.shape[1], dtype=torch.float64)
        h = torch.cat([ones, h.to(torch.float64)])
        if self.structured_inputs == 0:
            return h
        mono = torch.cat([ones, self.monomials(Xt[self.net_inputs :].to(torch.float64), axis=0)])
        return (mono[:, None, :] * h[None]).reshape(-1, h.shape[1])

    def set_head(self, A: torch.Tensor) -> None:
        """Set the last layer's rows of the r feature columns from ``A`` (P, m, r), the
        coefficients of :meth:`head_design`'s rows: feature column c of output i is
        ``sum_p design_p A[p, i, c]`` (over ``output_scale``)."""
        last, m, c, r = self.last_layer(), self.n_outputs, self.n_columns(), self.rank
        weight, bias = self.params[f"layer{last}.weight"], self.params[f"layer{last}.bias"]
        A4 = A.reshape(self.blocks, weight.shape[1] + 1, m, r)  # (block, hidden feature, output, column)
        W3 = weight.reshape(self.blocks, m, c, -1).clone()
        b3 = bias.reshape(self.blocks, m, c).clone()
        W3[:, :, :r] = A4[:, 1:].permute(0, 2, 3, 1).to(weight.dtype)
        b3[:, :, :r] = A4[:, 0].to(bias.dtype)
        self.params[f"layer{last}.weight"] = W3.reshape(weight.shape).contiguous()
        self.params[f"layer{last}.bias"] = b3.reshape(bias.shape).contiguous()
        self.invalidate()

    def _numpy_net(self) -> NumpyMLP:
        """The NumPy copy of the network on the unstructured inputs (cached; the structured
        inputs' standardisation is cached beside it in ``_np_accel``)."""
        if self._np is None:
            d = self.net_inputs
            mean, std = self.input_mean.numpy().astype(np.float64), self.input_std.numpy().astype(np.float64)
            self._np = NumpyMLP(self.params, self.config.activation, mean[:d], std[:d], float(self.output_scale))
            self._np_plain = self.structured_inputs == 0  # velocity inputs are structured ones too
            self._np_columns = (self.n_outputs, self.n_columns())
            self._np_accel = (mean[d:], 1.0 / std[d:])
            # the monomials 1, a, v, v_j v_k as products z'[first] z'[second] of z' = (1, v, a)
            kv, ka = self.config.velocity_inputs, self.config.acceleration_inputs
            pairs = [(0, 0)] + [(0, 1 + i) for i in range(kv, kv + ka)] + [(0, 1 + j) for j in range(kv)]
            pairs += [(1 + j, 1 + k) for j in range(kv) for k in range(j, kv)]
            self._np_order = (np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs]))
        return self._np

    def numpy_columns(self, x: np.ndarray) -> np.ndarray:
        """The columns (N, m, c) at raw inputs ``x`` (N, d), or (m, c) at one point (d,), in NumPy
        float64 (unchecked). One point costs about half as a (d,) vector as a (1, d) batch."""
        net = self._np if self._np is not None else self._numpy_net()
        if self._np_plain:  # the control loop's common case: the network alone
            return net(x).reshape(x.shape[:-1] + self._np_columns)
        d = self.net_inputs
        assert self._np_accel is not None and self._np_order is not None  # set beside _np
        mean, inv_std = self._np_accel
        if self.config.velocity_inputs:
            # the monomials (the constant first) times the blocks, as one matrix product
            first, second = self._np_order
            z = (x[..., d:] - mean) * inv_std
            z = np.concatenate((np.ones((*z.shape[:-1], 1)), z), axis=-1)
            mono = z[..., first] * z[..., second]  # every monomial as a product of two factors of (1, z)
            blocks = net(x[..., :d]).reshape(*x.shape[:-1], self.blocks, -1)
            out = (mono[..., None, :] @ blocks)[..., 0, :] if x.ndim > 1 else mono @ blocks
        else:  # acceleration inputs only
            out = self.combine(net(x[..., :d]), (x[..., d:] - mean) * inv_std)
        return out.reshape(x.shape[:-1] + self._np_columns)

    def head_square_norm(self) -> torch.Tensor:
        """The squared norm of the last layer's rows that produce the r feature columns."""
        A = self.params[f"layer{self.last_layer()}.weight"].reshape(self.blocks * self.n_outputs, self.n_columns(), -1)
        return (A[:, : self.rank] ** 2).sum()

    # -- rank truncation ---------------------------------------------------------------------------
    def truncate_rank(
        self, W: torch.Tensor, X: torch.Tensor, M: torch.Tensor, rank_tol: float
    ) -> tuple[torch.Tensor, np.ndarray]:
        """Keep the singular directions of W above ``rank_tol``: fold them into the last layer.

        The singular values are those of ``W L`` with ``L L^T`` the Gram matrix of the learned
        features over the training inputs: the singular values of the predictions ``W V(x)^T``,
        which do not change when the network rescales a feature and its weight inversely.
        Returns the new weights (T, k) and all the singular values.
        """
        rank = self.rank
        with torch.no_grad():
            V = self.torch_columns(X)[..., :rank].to(torch.float64)
            Vm = (V * M[..., None, None].to(torch.float64)).reshape(-1, rank)
            G = Vm.T @ Vm / M.sum().to(torch.float64)
            G = G + 1e-12 * torch.trace(G) * torch.eye(rank, dtype=torch.float64)
            L = torch.linalg.cholesky(G)
            U, S, Qt = torch.linalg.svd(W.to(torch.float64) @ L, full_matrices=False)
        k = max(1, int((S > rank_tol * S[0]).sum()))
        singular_values = S.numpy().copy()
        # V' = V L^-T Q_k, W' = U_k S_k
        Vt = torch.linalg.solve_triangular(L.T, Qt.T[:, :k], upper=True).T.to(self.dtype)
        U, S = U.to(self.dtype), S.to(self.dtype)
        last = self.last_layer()
        A, b = self.params[f"layer{last}.weight"], self.params[f"layer{last}.bias"]
        cols = self.n_columns(rank)
        # every block G_j has the same column layout: fold the change of basis into each
        rows = self.blocks * self.n_outputs
        A3, b3 = A.reshape(rows, cols, -1), b.reshape(rows, cols)
        P = Vt[:k]  # (k, r_old): new feature j = sum_i V_i Vt[j, i]
        newA = torch.einsum("mrh,kr->mkh", A3[:, :rank], P)
        newb = torch.einsum("mr,kr->mk", b3[:, :rank], P)
        if self.config.affine:
            newA = torch.cat([newA, A3[:, rank:]], dim=1)
            newb = torch.cat([newb, b3[:, rank:]], dim=1)
        self.rank = k
        self.params[f"layer{last}.weight"] = newA.reshape(-1, A.shape[1]).contiguous()
        self.params[f"layer{last}.bias"] = newb.reshape(-1).contiguous()
        self.invalidate()
        return (U[:, :k] * S[:k]).contiguous(), singular_values
