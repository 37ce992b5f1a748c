"""Swing-up and balance success per method (issue 22): seeded episodes on each split.

For each swing-up env, split and method, ``--episodes`` episodes (seeds ``--first-seed + i``) with
:class:`~tldr_gym.controllers.swingup.SwingupController` on the method's online model (the learned
ones from the shipped checkpoints of the tracking env of the same chain, adapted online from K = r
transitions, then RLS). Success is the env's (RealAIGym's): the goal tolerance reached by 8 s,
the tip above 0.9 of the reach since. Each finished cell is written at once, and a rerun with the
same configuration resumes from them; another configuration in the same file is refused.

    python benchmarks/swingup.py --envs tldr_gym/PendulumSwingup-v0 --out docs/results/swingup/pendulum.json
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch
from provenance import provenance, write_results
from tqdm import tqdm

import tldr_gym  # noqa: F401  (registers the envs)
from tldr_gym.envs import SWINGUP_ENVS
from tldr_gym.evaluation.swingup import SWINGUP_METHODS, evaluate_swingup
from tldr_gym.outputs import check_same, read_json


def table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| env | split | method | success | 95% interval | median time up (s) | median effort (N m s) | fallbacks |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        low, high = r["success_ci95"]
        t = r["median_time_to_upright"]
        lines.append(
            f"| {r['env'].split('/')[-1]} | {r['split']} | {r['method']} | {100 * r['success_rate']:.0f}% | "
            f"{100 * low:.0f}-{100 * high:.0f}% | {'-' if math.isnan(t) else f'{t:.2f}'} | {r['median_effort']:.1f} | "
            f"{r['fallbacks']} |"
        )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=list(SWINGUP_ENVS), choices=list(SWINGUP_ENVS), metavar="ID")
    p.add_argument("--splits", nargs="+", default=["test", "ood"], choices=["train", "test", "ood"])
    p.add_argument("--methods", nargs="+", default=list(SWINGUP_METHODS), choices=list(SWINGUP_METHODS))
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--sensing", default="ideal", choices=["ideal", "realistic"])
    p.add_argument("--out", required=True, help="a .json file; the markdown table goes beside it (.md)")
    args = p.parse_args()
    if args.episodes < 1:
        p.error(f"--episodes {args.episodes} is invalid; valid range is >= 1")
    torch.set_num_threads(1)
    where = provenance()
    config = {"episodes": args.episodes, "first_seed": args.first_seed, "sensing": args.sensing}
    out = Path(args.out)
    rows: list[dict[str, Any]] = []
    if out.exists():
        held = read_json(out)
        check_same(out, "swing-up results", held.get("config", {}), config)
        rows = held["results"]
    done = {(r["env"], r["split"], r["method"]) for r in rows}
    cells = [(e, s, m) for e in args.envs for s in args.splits for m in args.methods if (e, s, m) not in done]
    t0 = time.perf_counter()
    for env_id, split, method in tqdm(cells, desc="swing-up cells"):
        env = gym.make(env_id, split=split, sensing=args.sensing)
        started = time.perf_counter()
        result = evaluate_swingup(env, method, args.episodes, first_seed=args.first_seed)
        result.update(env=env_id, split=split, method=method, commit=where["commit"])
        result["wall_time_s"] = time.perf_counter() - started
        rows.append(result)
        write_results(out, {**where, "config": config, "results": rows}, table(rows))
        tqdm.write(f"{env_id} {split} {method}: {100 * result['success_rate']:.0f}% ({time.perf_counter() - t0:.0f} s)")
    print(table(rows))


if __name__ == "__main__":
    main()
