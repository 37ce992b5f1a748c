"""How often a realistic-sensing model's 2-std interval holds its own next row.

For each env and least-squares method, ``--episodes`` seeded test episodes in realistic sensing
(default sensor model, the harness's policies, shipped pretrained models) run in one batch. Each
model's :attr:`~tldr_gym.controllers.adaptation.LinearRLSModel.interval_coverage` is the share of
its a-priori innovations (every filtered row it learns from by RLS, after the first) that fell
inside ``+-2`` times its :attr:`~tldr_gym.controllers.adaptation.LinearRLSModel.predictive_std` as
it stood before that row. A calibrated 2-std interval covers 95%.

    python benchmarks/calibration.py --out docs/results/control/calibration.json
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from provenance import provenance, write_results
from tqdm import tqdm

import tldr_gym  # noqa: F401  (registers the envs)
from tldr_gym.envs import env_spec
from tldr_gym.evaluation.loop import rollout_batch
from tldr_gym.policies.measured import MeasuredBatchedPolicy, transition_estimator
from tldr_gym.policies.methods import batched_policy

ENVS = ("tldr_gym/Pendulum-v0", "tldr_gym/TwoLinkArm-v0", "tldr_gym/Acrobot-v0")
METHODS = ("regressor", "tldr", "tldr-rb")


def coverage(env_id: str, method: str, episodes: int) -> np.ndarray:
    """Each episode's interval coverage."""
    spec = env_spec(env_id)
    envs = gym.make_vec(
        env_id,
        episodes,
        vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode.DISABLED,
        max_episode_steps=spec.max_episode_steps,
        split="test",
        sensing="realistic",
    )
    seeds = list(range(episodes))
    policy = batched_policy(method, envs, seed=seeds, checkpoints="pretrained")
    rollout_batch(envs, MeasuredBatchedPolicy(policy, transition_estimator(envs)), seeds, spec.max_episode_steps)
    envs.close()
    return np.asarray(policy.controller.model.interval_coverage, dtype=np.float64)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=list(ENVS))
    p.add_argument("--methods", nargs="+", default=list(METHODS))
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--out", default=None, help="a .json file; the markdown table goes beside it (.md)")
    args = p.parse_args()
    if args.episodes < 1:
        p.error(f"--episodes {args.episodes} is invalid; valid range is >= 1")
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    for env_id in tqdm(args.envs, desc="envs"):
        for method in args.methods:
            c = coverage(env_id, method, args.episodes)
            rows.append(
                {
                    "env": env_id,
                    "method": method,
                    "mean": float(np.nanmean(c)),
                    "min": float(np.nanmin(c)),
                    "max": float(np.nanmax(c)),
                    "episodes": c.tolist(),
                }
            )
    lines = ["| env | method | mean 2-std coverage | episodes' range |", "|---|---|---:|---:|"]
    lines += [f"| {r['env']} | {r['method']} | {r['mean']:.3f} | {r['min']:.3f}-{r['max']:.3f} |" for r in rows]
    text = "\n".join(lines)
    print(text)
    if args.out:
        doc = {
            **provenance(),
            "episodes": args.episodes,
            "split": "test",
            "sensing": "realistic",
            "wall_time_s": time.perf_counter() - t0,
            "results": rows,
        }
        write_results(args.out, doc, text)


if __name__ == "__main__":
    main()
