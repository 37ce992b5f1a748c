"""stable-baselines3 on these small networks: SAC training speed with torch's default thread count
against one thread, side by side in one process (alternating rounds).

    .venv/bin/python benchmarks/sb3_threads.py [--steps 600] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np
import stable_baselines3 as sb3
import torch

import tldr_gym  # noqa: F401


def steps_per_second(threads: int, steps: int) -> float:
    torch.set_num_threads(threads)
    env = gym.make("tldr_gym/TwoLinkArm-v0", split="train", max_episode_steps=200)
    model = sb3.SAC("MlpPolicy", env, seed=0, device="cpu", verbose=0, learning_starts=100)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    return steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", default=None, help="write the result as JSON here")
    args = ap.parse_args()
    default = torch.get_num_threads()
    rates: dict[int, list[float]] = {default: [], 1: []}
    for _ in range(args.rounds):
        for threads in rates:
            rates[threads].append(steps_per_second(threads, args.steps))
    med = {t: float(np.median(v)) for t, v in rates.items()}
    result = {
        "default_threads": default,
        "steps_per_second": {str(t): v for t, v in med.items()},
        "speedup_one_thread": med[1] / med[default],
    }
    print(json.dumps(result, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
