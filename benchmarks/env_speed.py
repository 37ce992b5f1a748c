"""Steps per second of tldr-gym's envs next to Gymnasium's, measured side by side in one run.

Each contender runs ``--steps`` steps per round with pre-drawn actions; the rounds go round-robin
over the contenders (so machine noise hits all alike) and the median round counts. Ours and
Gymnasium's are both made with ``gym.make`` (same wrappers: TimeLimit, OrderEnforcing, the
passive checker). ``raw mj_step`` is a bare MuJoCo loop on our compiled model: the floor.

    python benchmarks/env_speed.py --out benchmarks/results
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
from tqdm import tqdm

import tldr_gym
from tldr_gym.envs import ENV_IDS

OURS = tuple(ENV_IDS)
PEERS = ("Acrobot-v1", "InvertedDoublePendulum-v5")


def env_runner(env_id: str, n_steps: int):
    env = gym.make(env_id)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    space = env.action_space
    if isinstance(space, gym.spaces.Discrete):
        actions = list(rng.integers(0, space.n, n_steps))
    else:
        actions = list(rng.uniform(space.low, space.high, (n_steps,) + space.shape).astype(space.dtype))

    def run() -> float:
        start = time.perf_counter()
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()
        return time.perf_counter() - start

    return run


def raw_runner(env_id: str, n_steps: int):
    env = gym.make(env_id).unwrapped
    env.reset(seed=0)
    model, data = env.model, env.data
    actions = np.random.default_rng(0).uniform(-1, 1, (n_steps, model.nu))

    def run() -> float:
        start = time.perf_counter()
        for a in actions:
            data.ctrl[:] = a
            mujoco.mj_step(model, data)
        return time.perf_counter() - start

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=5000, help="steps per round")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args()
    warnings.filterwarnings("ignore")

    contenders = {env_id: env_runner(env_id, args.steps) for env_id in OURS + PEERS}
    contenders |= {f"raw mj_step ({env_id.split('/')[1]})": raw_runner(env_id, args.steps) for env_id in OURS}
    times: dict[str, list[float]] = {name: [] for name in contenders}
    for _ in tqdm(range(args.rounds), desc="rounds"):
        for name, run in contenders.items():
            times[name].append(run())

    rates = {name: args.steps / float(np.median(t)) for name, t in times.items()}
    reference = rates["Acrobot-v1"]
    rows = [
        {"env": name, "steps_per_s": round(rate), "vs_gymnasium_acrobot": round(rate / reference, 2)}
        for name, rate in rates.items()
    ]
    print("\n| env | steps/s | x Gymnasium Acrobot-v1 |\n|---|---:|---:|")
    for row in rows:
        print(f"| {row['env']} | {row['steps_per_s']:,} | {row['vs_gymnasium_acrobot']:.2f} |")
    ratio = rates["tldr_gym/Acrobot-v0"] / reference
    print(f"\nAcrobot-v0 / Acrobot-v1 = {ratio:.2f} (target >= 2)")
    args.out.mkdir(parents=True, exist_ok=True)
    result = {
        "benchmark": "env_speed",
        "steps_per_round": args.steps,
        "rounds": args.rounds,
        "machine": {
            "python": platform.python_version(),
            "processor": platform.machine(),
            "mujoco": mujoco.__version__,
            "gymnasium": gym.__version__,
            "tldr_gym": tldr_gym.__version__,
        },
        "results": rows,
        "acrobot_ratio": round(ratio, 3),
    }
    path = args.out / "env_speed.json"
    path.write_text(json.dumps(result, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
