"""Adaptation and meta-training speed, side by side in one run.

    .venv/bin/python benchmarks/meta_speed.py [--out runs/meta_speed.json] [--repeats 50]

Measures, on the dipole with the paper's network (2 x 8 tanh) for every method:

- adaptation latency on a 2-shot and a 50-shot support set: TLDR's closed-form Bayesian solve
  against MAML's and ANIL's 50 SGD steps and CoDA's 50 Adam steps on the context (medians);
- TLDR meta-training with the paper's configuration: 5000 Adam steps, T = 9 tasks x 400 points
  (Adam only, no L-BFGS refinement), one torch thread (``--threads 1 2`` adds two).

Prints a table and writes JSON. Tests never assert timings; this reports them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from tldr_gym.meta import make_learner
from tldr_gym.meta.tasks import grid_tasks


def median_seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/meta_speed.json", help="JSON output path")
    parser.add_argument("--repeats", type=int, default=50, help="timed repeats per adaptation figure")
    parser.add_argument("--train-steps", type=int, default=5000, help="TLDR meta-training Adam steps")
    parser.add_argument(
        "--threads",
        type=int,
        nargs="+",
        default=[1],
        help="torch thread counts for meta-training "
        "(2 threads on a shared 2-core machine oversubscribed: 627 s measured)",
    )
    args = parser.parse_args(argv)

    torch.set_num_threads(1)
    train = grid_tasks("dipole", "train")
    test = grid_tasks("dipole", "test")[1]
    # briefly trained learners: adaptation cost does not depend on how well they were trained
    # (the paper's learners: tldr-rb needs joint-space inputs, and adapts as TLDR does)
    brief = {"tldr": {"steps": 200}, "maml": {"steps": 20}, "anil": {"steps": 20}, "coda": {"steps": 200}}
    methods = tuple(brief)
    learners = {m: make_learner(m, 2, 1, 2, **brief[m]).meta_train(train) for m in methods}
    rng = np.random.default_rng(0)
    adapt = {}
    for shots in (2, 50):
        idx = rng.choice(test.x.shape[0], shots, replace=False)
        x, y = test.x[idx], test.y[idx]
        for m, learner in learners.items():
            reps = args.repeats if m == "tldr" else max(5, args.repeats // 5)
            adapt[(m, shots)] = median_seconds(lambda learner=learner, x=x, y=y: learner.adapt(x, y), reps)
    xq = test.x[:1]
    adapted = learners["tldr"].adapt(test.x[:2], test.y[:2])
    predict_1 = median_seconds(lambda: adapted.predict(xq[0]), 2000)
    features_1 = median_seconds(lambda: learners["tldr"].features(xq[0]), 2000)

    train_times = {}
    for threads in args.threads:
        torch.set_num_threads(threads)
        learner = make_learner("tldr", 2, 1, 2, steps=args.train_steps)
        t0 = time.perf_counter()
        learner.meta_train(train)
        train_times[threads] = {
            "seconds": time.perf_counter() - t0,
            "final_relative_mse": learner.history[-1]["relative_mse"],
        }
    torch.set_num_threads(1)

    rows = []
    print(f"{'adaptation (median)':<28}{'2 shots':>12}{'50 shots':>12}{'x TLDR (2)':>12}{'x TLDR (50)':>12}")
    for m in methods:
        a2, a50 = adapt[(m, 2)], adapt[(m, 50)]
        r2, r50 = a2 / adapt[("tldr", 2)], a50 / adapt[("tldr", 50)]
        steps = "closed form" if m == "tldr" else "50 steps"
        print(f"{m + ' (' + steps + ')':<28}{a2 * 1e3:>10.3f}ms{a50 * 1e3:>10.3f}ms{r2:>11.0f}x{r50:>11.0f}x")
        rows.append(
            {
                "method": m,
                "adapt_seconds_2_shots": a2,
                "adapt_seconds_50_shots": a50,
                "ratio_to_tldr_2_shots": r2,
                "ratio_to_tldr_50_shots": r50,
            }
        )
    print(f"TLDR predict, one point: {predict_1 * 1e6:.1f} us; features, one point: {features_1 * 1e6:.1f} us")
    for threads, t in train_times.items():
        print(
            f"TLDR meta-training, {args.train_steps} Adam steps, T=9 x 400 points, {threads} thread(s): "
            f"{t['seconds']:.2f} s (final relative MSE {t['final_relative_mse']:.1e})"
        )
    payload = {
        "adaptation": rows,
        "tldr_predict_one_point_seconds": predict_1,
        "tldr_features_one_point_seconds": features_1,
        "tldr_meta_training": {str(k): v for k, v in train_times.items()},
        "train_steps": args.train_steps,
        "network": "2 x 8 tanh, dipole (2 inputs, 1 output, r = 2)",
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "torch": torch.__version__,
            "load_average": os.getloadavg(),
        },
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(payload, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
