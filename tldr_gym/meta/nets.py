"""Small functional MLPs shared by every learner: seeded init, a torch and a NumPy forward pass.

Parameters live in a plain ``dict[str, Tensor]`` (``layer{i}.weight``, ``layer{i}.bias``), so
MAML can call the network with adapted parameters (``torch.func``-style) and TLDR can export an
identical NumPy forward pass for control loops. Inputs are standardised by fixed statistics
(``input_mean``, ``input_std``) stored with the parameters.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from numba import njit

from tldr_gym.compiled import notice_compilation

notice_compilation()  # a line on stderr when these kernels compile (Numba's cache is cold)

ACTIVATIONS = ("tanh", "relu", "softplus")
_FLOAT64 = np.dtype(np.float64)


def check_activation(name: str) -> str:
    if name not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; valid activations are {', '.join(ACTIVATIONS)}")
    return name


def layer_sizes(input_dim: int, hidden: Sequence[int], output_dim: int) -> list[int]:
    for name, v in (("input_dim", input_dim), ("output_dim", output_dim)):
        if not (isinstance(v, (int, np.integer)) and v >= 1):
            raise ValueError(f"{name} = {v!r} is invalid; valid range is integers >= 1")
    hidden = list(hidden)
    if not all(isinstance(h, (int, np.integer)) and h >= 1 for h in hidden):
        raise ValueError(f"hidden = {hidden!r} is invalid; every width must be an integer >= 1")
    return [int(input_dim), *map(int, hidden), int(output_dim)]


DTYPES = {"float32": torch.float32, "float64": torch.float64}


def torch_dtype(name: str) -> torch.dtype:
    if name not in DTYPES:
        raise ValueError(f"unknown dtype {name!r}; valid dtypes are {', '.join(DTYPES)}")
    return DTYPES[name]


def init_mlp(
    sizes: Sequence[int], generator: torch.Generator, dtype: torch.dtype = torch.float64
) -> dict[str, torch.Tensor]:
    """Glorot-uniform weights and zero biases, every draw from ``generator``."""
    params: dict[str, torch.Tensor] = {}
    for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        bound = float(np.sqrt(6.0 / (fan_in + fan_out)))
        w = (torch.rand(fan_out, fan_in, generator=generator, dtype=torch.float64) * 2 - 1) * bound
        params[f"layer{i}.weight"] = w.to(dtype)
        params[f"layer{i}.bias"] = torch.zeros(fan_out, dtype=dtype)
    return params


def n_layers(params: Mapping[str, object]) -> int:
    return sum(1 for k in params if k.startswith("layer") and k.endswith(".weight"))


def torch_activation(name: str):
    return {"tanh": torch.tanh, "relu": torch.relu, "softplus": torch.nn.functional.softplus}[name]


def _np_act(name: str):
    """The activation as a NumPy ufunc call ``f(z, out=...)``."""
    if name == "tanh":
        return np.tanh
    if name == "relu":
        return lambda z, out=None: np.maximum(z, 0.0, out=out)
    return lambda z, out=None: np.logaddexp(0.0, z, out=out)


def mlp_forward(
    params: Mapping[str, torch.Tensor],
    x: torch.Tensor,
    activation: str,
    input_mean: torch.Tensor,
    input_std: torch.Tensor,
) -> torch.Tensor:
    """The network's output for ``x`` (..., d): shape (..., output_dim)."""
    lead = x.shape[:-1]
    h = mlp_hidden(params, ((x - input_mean) / input_std).reshape(-1, x.shape[-1]), activation)
    return h.reshape(*lead, h.shape[-1])


def mlp_hidden(params: Mapping[str, torch.Tensor], h: torch.Tensor, activation: str) -> torch.Tensor:
    """The network on already standardised inputs ``h`` (n, d): (n, output_dim)."""
    act = torch_activation(activation)
    k = n_layers(params)
    for i in range(k):
        h = torch.addmm(params[f"layer{i}.bias"], h, params[f"layer{i}.weight"].T)
        if i < k - 1:
            h = act(h)
    return h


class NumpyMLP:
    """A frozen NumPy copy of an MLP: the same maths as :func:`mlp_forward` (times ``output_scale``), no torch.

    A batch (N, d) runs as NumPy matrix products; one point (d,), a control loop's call, runs as
    one compiled pass (:func:`_point_forward`), equal to the batch of one to round-off: NumPy's
    nine calls on vectors cost about 4.3 us for the arm's network, the compiled pass 2.8
    (``benchmarks/network_point.py``)."""

    def __init__(
        self,
        params: Mapping[str, torch.Tensor | np.ndarray],
        activation: str,
        input_mean: np.ndarray,
        input_std: np.ndarray,
        output_scale: float = 1.0,
    ):
        k = n_layers(params)
        as_np = lambda t: (
            t.detach().cpu().numpy().astype(np.float64) if isinstance(t, torch.Tensor) else np.asarray(t, np.float64)
        )
        self.weights = [np.ascontiguousarray(as_np(params[f"layer{i}.weight"]).T) for i in range(k)]
        self.biases = [as_np(params[f"layer{i}.bias"]).copy() for i in range(k)]
        self.activation = check_activation(activation)
        self._act = _np_act(activation)
        self.input_mean = np.asarray(as_np(input_mean), np.float64).copy()
        self.inv_std = 1.0 / np.asarray(as_np(input_std), np.float64)
        self._hidden = tuple(zip(self.weights[:-1], self.biases[:-1]))
        # the output's scale folded into the last layer: one multiplication fewer per call
        self._out_weight, self._out_bias = self.weights[-1] * output_scale, self.biases[-1] * output_scale
        # the one-point pass's parameters in one array: the standardisation, then each layer's
        # transposed weight (outputs, inputs) and bias, at the offsets of ``_layout``
        layers = [*self._hidden, (self._out_weight, self._out_bias)]
        parts, layout, offset = [self.input_mean, self.inv_std], [], 2 * self.input_mean.shape[0]
        for w, b in layers:
            layout.append((w.shape[1], w.shape[0], offset))  # outputs, inputs
            parts += [w.T.ravel(), b]
            offset += w.size + b.size
        self._packed = np.concatenate(parts)
        self._layout = np.array(layout, dtype=np.int64)
        self._activation_code = ACTIVATIONS.index(self.activation)
        self._out_dim = self._out_bias.shape[0]
        self._point_shape = self.input_mean.shape

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """The output (N, output_dim) for inputs ``x`` (N, d), or (output_dim,) for one point (d,).

        One point is best passed as a (d,) float64 vector: the compiled pass, less than half the
        cost of a batch of one (another dtype or width takes NumPy's path, and its errors).
        """
        if x.ndim == 1 and x.dtype is _FLOAT64 and x.shape == self._point_shape:
            out = np.empty(self._out_dim)
            _point_forward(x, self._packed, self._layout, self._activation_code, out)
            return out
        h = (x - self.input_mean) * self.inv_std
        product = np.dot if h.ndim == 1 else np.matmul
        act = self._act
        for w, b in self._hidden:
            h = product(h, w)
            h += b  # in place: the same sums, one temporary fewer
            h = act(h, out=h)
        h = product(h, self._out_weight)
        h += self._out_bias
        return h


# reassociated sums (vectorised dot products), fused multiply-adds; NaN and infinity propagate as
# in NumPy (no fast-math assumption that they are absent)
@njit(cache=True, error_model="numpy", fastmath={"reassoc", "contract"})
def _point_forward(x: Any, packed: Any, layout: Any, activation: int, out: Any) -> None:
    """:class:`NumpyMLP` at one point ``x`` (d,) into ``out`` (output_dim,); ``packed`` and
    ``layout`` as the class builds them, ``activation`` the index in :data:`ACTIVATIONS`."""
    d = x.shape[0]
    h = np.empty(d)
    for i in range(d):
        h[i] = (x[i] - packed[i]) * packed[d + i]
    last = layout.shape[0] - 1
    for layer in range(last + 1):
        n_out, n_in, offset = layout[layer, 0], layout[layer, 1], layout[layer, 2]
        end = offset + n_out * n_in
        w, b = packed[offset:end].reshape((n_out, n_in)), packed[end : end + n_out]  # views
        g = out if layer == last else np.empty(n_out)
        for j in range(n_out):
            s = 0.0
            for i in range(n_in):
                s += h[i] * w[j, i]
            g[j] = s + b[j]
        if layer < last:
            for j in range(n_out):
                g[j] = _activate(g[j], activation)
            h = g


@njit(cache=True, error_model="numpy")
def _activate(z: float, activation: int) -> float:
    if activation == 0:
        return math.tanh(z)
    if activation == 1:
        return z if z > 0.0 or z != z else 0.0  # NumPy's maximum(z, 0.0): NaN stays NaN
    # softplus as NumPy's logaddexp(0, z)
    if z == 0.0:
        return math.log(2.0)
    if z > 0.0:
        return z + math.log1p(math.exp(-z))
    if z < 0.0:
        return math.log1p(math.exp(z))
    return z  # NaN


def mlp_hidden_t(params: Mapping[str, torch.Tensor], h: torch.Tensor, activation: str) -> torch.Tensor:
    """:func:`mlp_hidden` features-major: ``h`` (d, n) standardised inputs as columns, returns
    (output_dim, n). The same maths; skinny products run faster in this layout."""
    act = torch_activation(activation)
    k = n_layers(params)
    for i in range(k):
        h = torch.addmm(params[f"layer{i}.bias"][:, None], params[f"layer{i}.weight"], h)
        if i < k - 1:
            h = act(h)
    return h


def input_statistics(x: np.ndarray, min_std: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation per input column (a floor keeps constant columns finite)."""
    mean = x.mean(axis=0)
    std = x.std(axis=0)
    scale = max(float(np.max(std)), 1.0)
    return mean, np.maximum(std, min_std * scale)
