"""Train the shipped RL baselines to their plateau and write their learning curves.

For each (env, method) asked: ``tldr-gym train-rl`` with ``--eval-every`` (the median steady RMSE
of the deterministic policy on the 8 validation episodes of the train split, seeds 300000 + i),
stopping at the step budget or when the curve flattens; the policy of the best evaluation is
kept. Then:

- ``tldr_gym/pretrained/<Env>/<method>/``: its ``policy.safetensors`` and ``config.json``;
- ``docs/results/rl/<Env>-<method>.csv`` / ``.png``: the learning curve, with the nominal and PD
  controllers' scores on the same validation episodes;
- ``docs/results/rl/training.json``: per run the steps, the wall time and the best score.

One run at a time (``torch.set_num_threads(1)``)::

    .venv/bin/python scripts/train_rl_baselines.py --runs TwoLinkArm-v0:sac-residual:150000 ...
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs" / "results" / "rl"
PRETRAINED = ROOT / "tldr_gym" / "pretrained"


def baselines(env_id: str, seeds: list[int]) -> dict[str, float]:
    """Median validation steady RMSE of the nominal and PD controllers on ``seeds``."""
    import gymnasium as gym

    from tldr_gym.evaluation.loop import rollout
    from tldr_gym.evaluation.metrics import episode_metrics
    from tldr_gym.policies.methods import make_policy

    env = gym.make(env_id, split="train")
    out = {}
    for method in ("nominal", "pd"):
        scores = []
        for s in seeds:
            ep = rollout(env, make_policy(method, env), seed=s)
            scores.append(episode_metrics(ep["tracking_error"], ep["applied_torque"], 0, ep.steps)["steady_rmse"])
        out[method] = float(np.median(scores))
    return out


def main(argv: list[str] | None = None) -> int:
    from tldr_gym.policies.rl_checkpoints import split_method
    from tldr_gym.training.rl import RLConfig, train_rl, write_curve

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", nargs="+", required=True, metavar="ENV:METHOD:STEPS")
    p.add_argument("--eval-every", type=int, default=10_000)
    p.add_argument("--patience", type=int, default=5)
    p.add_argument("--out", default="runs/rl")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    DOCS.mkdir(parents=True, exist_ok=True)
    record_path = DOCS / "training.json"
    record = json.loads(record_path.read_text()) if record_path.is_file() else {}
    for run in args.runs:
        name, method, steps = run.split(":")
        env_id = f"tldr_gym/{name}"
        algo, residual = split_method(method)
        out = Path(args.out) / name / method
        cfg = RLConfig(
            env_id,
            int(steps),
            str(out),
            algo=algo,
            residual=residual,
            seed=args.seed,
            eval_every=args.eval_every,
            patience=args.patience,
        )
        t0 = time.perf_counter()
        meta = train_rl(cfg, progress=False)
        wall = meta["wall_time"] if meta.get("reused") else time.perf_counter() - t0  # reused: its training's
        refs = baselines(env_id, meta["validation_seeds"])
        write_curve(DOCS, meta["curve"], f"{method} on {name}", refs)
        shutil.move(DOCS / "learning_curve.csv", DOCS / f"{name}-{method}.csv")
        shutil.move(DOCS / "learning_curve.png", DOCS / f"{name}-{method}.png")
        target = PRETRAINED / name / method
        target.mkdir(parents=True, exist_ok=True)
        for f in ("config.json", "policy.safetensors"):
            shutil.copyfile(out / f, target / f)
        record[f"{name}/{method}"] = {
            "steps_budget": cfg.steps,
            "steps_trained": meta["steps_trained"],
            "stopped": meta["stopped"],
            "selected_step": meta["selected_step"],
            "best_median_validation_steady_rmse": meta["selected_median_steady_rmse"],
            "validation_nominal": refs["nominal"],
            "validation_pd": refs["pd"],
            "wall_time": wall,
            "eval_wall_time": meta["eval_wall_time"],
            "steps_per_second": meta["steps_per_second"],
        }
        record_path.write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
        print(f"{name}/{method}: {json.dumps(record[f'{name}/{method}'])}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
