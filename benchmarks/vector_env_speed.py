"""Microseconds per env-step of the vector env, of SyncVectorEnv over gym.make envs, and of raw mj_step.

For each registered env and N sub-envs, three contenders step the same N episodes side by side in one
process: ``vector`` is ``gym.make_vec(id, N, vectorization_mode="vector_entry_point")``
(:class:`tldr_gym.envs.vector.TrackingVectorEnv`), ``sync`` is Gymnasium's ``SyncVectorEnv`` over N
``gym.make`` envs (``vectorization_mode="sync"``), ``mj_step`` a bare loop that writes the controls
and calls ``mujoco.mj_step`` on the same N models (the floor). Each contender runs ``--steps`` batch
steps per round with pre-drawn actions (both envs autoreset as episodes end, as in use); the rounds
go round-robin over the contenders, so machine noise hits all alike, and the median round counts.

    python benchmarks/vector_env_speed.py --out benchmarks/results/vector_env_speed.json
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
from tqdm import tqdm

import tldr_gym
from tldr_gym.envs import ENVS

SIZES = (1, 8, 32)


def actions_for(env_id: str, n: int, n_steps: int) -> np.ndarray:
    limits = np.asarray(ENVS[env_id].torque_limits)
    return np.random.default_rng(0).uniform(-0.5 * limits, 0.5 * limits, (n_steps, n, len(limits)))


def env_runner(envs: gym.vector.VectorEnv, actions: np.ndarray) -> Callable[[], float]:
    envs.reset(seed=0)

    def run() -> float:
        start = time.perf_counter()
        for a in actions:
            envs.step(a)
        return time.perf_counter() - start

    return run


def mj_step_runner(env_id: str, n: int, actions: np.ndarray) -> Callable[[], float]:
    source = gym.make_vec(env_id, n, vectorization_mode="vector_entry_point")
    source.reset(seed=0)
    models = [env.model for env in source.envs]  # the episodes' own parameters
    datas = []
    for env in source.envs:
        data = mujoco.MjData(env.model)
        data.qpos[:], data.qvel[:] = env.data.qpos, env.data.qvel
        datas.append(data)
    step = mujoco.mj_step
    work = [list(zip(models, datas, a)) for a in actions]

    def run() -> float:
        start = time.perf_counter()
        for batch in work:
            for model, data, u in batch:
                data.ctrl[:] = u
                step(model, data)
        return time.perf_counter() - start

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=200, help="batch steps per round")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), help="numbers of sub-envs N")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/vector_env_speed.json"))
    args = parser.parse_args()
    if args.steps < 1 or args.rounds < 1 or min(args.sizes) < 1:
        parser.error(f"--steps, --rounds and --sizes must be >= 1, got {args.steps}, {args.rounds}, {args.sizes}")
    if args.out.suffix != ".json":
        parser.error(f"--out must name a .json file, got {str(args.out)!r}")
    warnings.filterwarnings("ignore")

    contenders: dict[tuple[str, int, str], Callable[[], float]] = {}
    for env_id in ENVS:
        for n in args.sizes:
            actions = actions_for(env_id, n, args.steps)
            vector = gym.make_vec(env_id, n, vectorization_mode="vector_entry_point")
            sync = gym.make_vec(env_id, n, vectorization_mode="sync")
            contenders[env_id, n, "vector"] = env_runner(vector, actions)
            contenders[env_id, n, "sync"] = env_runner(sync, actions)
            contenders[env_id, n, "mj_step"] = mj_step_runner(env_id, n, actions)
    times: dict[tuple[str, int, str], list[float]] = {key: [] for key in contenders}
    for _ in tqdm(range(args.rounds), desc="rounds"):
        for key, run in contenders.items():
            times[key].append(run())

    def us(env_id: str, n: int, name: str) -> float:
        return 1e6 * float(np.median(times[env_id, n, name])) / (args.steps * n)

    cases = []
    for env_id in ENVS:
        for n in args.sizes:
            vector, sync, raw = us(env_id, n, "vector"), us(env_id, n, "sync"), us(env_id, n, "mj_step")
            cases.append(
                {
                    "env": env_id,
                    "n": n,
                    "vector_us": round(vector, 3),
                    "sync_us": round(sync, 3),
                    "mj_step_us": round(raw, 3),
                    "ratio_vector_to_mj_step": round(vector / raw, 3),
                }
            )
    print(
        f"\nmicroseconds per env-step, median of {args.rounds} rounds of {args.steps} batch steps\n\n"
        "| env | N | vector env | SyncVectorEnv | raw mj_step | vector / mj_step | Sync / vector |\n"
        "|---|---:|---:|---:|---:|---:|---:|"
    )
    for case in cases:
        print(
            f"| {str(case['env']).split('/')[1]} | {case['n']} | {case['vector_us']:.2f} | {case['sync_us']:.2f} | "
            f"{case['mj_step_us']:.2f} | {case['ratio_vector_to_mj_step']:.2f} | "
            f"{float(case['sync_us']) / float(case['vector_us']):.2f} |"
        )
    result = {
        "benchmark": "vector_env_speed",
        "steps_per_round": args.steps,
        "rounds": args.rounds,
        "machine": {
            "python": platform.python_version(),
            "processor": platform.machine(),
            "mujoco": mujoco.__version__,
            "gymnasium": gym.__version__,
            "numpy": np.__version__,
            "tldr_gym": tldr_gym.__version__,
        },
        "cases": cases,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
