"""One point through TLDR's network, the call an episode's control step makes twice: the compiled
pass against NumPy and torch, side by side in one process.

On the shipped arm checkpoint's network (``TwoLinkArm-v0`` / ``tldr``: 8 inputs, two hidden
layers of 64, tanh, 28 outputs) at random points of the training inputs' scale, each contender's
fastest of ``--repeats`` rounds of ``--calls`` calls:

- ``compiled``: :class:`~tldr_gym.meta.nets.NumpyMLP` on a (d,) vector (its Numba pass);
- ``numpy_vector``: the same maths as NumPy calls on the vector (standardise, then ``dot``, ``+=``
  and ``tanh`` per layer: the pass the compiled one replaced);
- ``numpy_batch_of_one``: ``NumpyMLP`` on a (1, d) batch (NumPy matrix products);
- ``torch``: :func:`~tldr_gym.meta.nets.mlp_forward` on a (1, d) tensor, no autograd.

It reports microseconds per call, each as a ratio to ``compiled``, and the largest difference from
the batch of one (round-off: the compiled pass reassociates its sums).

    python benchmarks/network_point.py [--out docs/results/control/network_point.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch

from tldr_gym import pretrained
from tldr_gym.meta.nets import NumpyMLP, mlp_forward


def fastest_us(fn, calls: int, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, time.perf_counter() - start)
    return 1e6 * best / calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", type=Path, default=None, help="write the timings to this .json file")
    args = parser.parse_args()
    if min(args.calls, args.repeats) < 1:
        parser.error(f"--calls and --repeats must be >= 1, got {args.calls} and {args.repeats}")
    if args.out is not None and args.out.suffix != ".json":
        parser.error(f"--out must name a .json file, got {str(args.out)!r}")
    torch.set_num_threads(1)
    learner = pretrained.load("TwoLinkArm-v0", "tldr")
    fn = learner.net
    d = fn.net_inputs
    mean, std = fn.input_mean.numpy()[:d].astype(np.float64), fn.input_std.numpy()[:d].astype(np.float64)
    params = {k: v.to(torch.float64) for k, v in fn.params.items()}
    net = NumpyMLP(params, fn.config.activation, mean, std)
    x = mean + std * np.random.default_rng(0).normal(size=d)
    xb, xt = x[None], torch.from_numpy(x[None])
    mean_t, std_t = torch.from_numpy(mean), torch.from_numpy(std)
    hidden, out_w, out_b = net._hidden, net._out_weight, net._out_bias

    def numpy_vector() -> np.ndarray:
        h = (x - mean) * net.inv_std
        for w, b in hidden:
            h = np.dot(h, w)
            h += b
            h = np.tanh(h, out=h)
        h = np.dot(h, out_w)
        h += out_b
        return h

    def torch_row() -> torch.Tensor:
        with torch.no_grad():
            return mlp_forward(params, xt, fn.config.activation, mean_t, std_t)

    contenders = {
        "compiled": lambda: net(x),
        "numpy_vector": numpy_vector,
        "numpy_batch_of_one": lambda: net(xb),
        "torch": torch_row,
    }
    for f in contenders.values():
        f()  # compile, warm up
    times: dict[str, list[float]] = {name: [] for name in contenders}
    for _ in range(args.repeats):  # round-robin: the machine's noise hits every contender alike
        for name, f in contenders.items():
            times[name].append(fastest_us(f, args.calls, 1))
    us = {name: min(t) for name, t in times.items()}
    gap = float(np.max(np.abs(net(x) - net(xb)[0])))
    sizes = [w.shape[0] for w, _ in hidden] + [out_w.shape[0], out_w.shape[1]]
    activation = fn.config.activation
    print(f"one point through the arm's TLDR network (layers {sizes}, {activation}), fastest of {args.repeats}")
    print("| pass | us per call | x compiled |")
    print("|---|---:|---:|")
    for name, t in us.items():
        print(f"| {name} | {t:.2f} | {t / us['compiled']:.2f} |")
    print(f"largest difference from the batch of one: {gap:.1e}")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        record = {
            "us_per_call": us,
            "ratio_to_compiled": {name: t / us["compiled"] for name, t in us.items()},
            "max_abs_difference_from_batch_of_one": gap,
            "layers": sizes,
            "calls": args.calls,
            "repeats": args.repeats,
            "machine": platform.platform(),
            "numpy": np.__version__,
            "torch": torch.__version__,
        }
        args.out.write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
