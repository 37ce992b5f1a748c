"""``tldr-gym evaluate``, ``tldr-gym train-rl`` and ``tldr-gym benchmark``: the closed-loop benchmark."""

from __future__ import annotations

import argparse


def add_commands(sub: argparse._SubParsersAction) -> None:
    from tldr_gym.evaluation.names import METHODS  # no heavy imports here

    p = sub.add_parser("evaluate", help="run control methods on the same seeded episodes and report tracking RMSE")
    p.add_argument("--env", required=True, help="a registered id, e.g. tldr_gym/TwoLinkArm-v0")
    p.add_argument("--methods", nargs="+", required=True, metavar="M", help=f"any of: {' '.join(METHODS)}")
    p.add_argument("--episodes", type=int, default=20, help="seeded episodes per method (default 20)")
    p.add_argument("--split", default="test", help="parameter split: train, test or ood (default test)")
    p.add_argument("--shots", type=int, default=None, help="adaptation shots K (default 2r, r the true rank)")
    p.add_argument("--sweep", type=int, nargs="*", default=[], metavar="K", help="extra K values: the shots sweep")
    p.add_argument("--out", required=True, help="output directory (rerun to resume)")
    p.add_argument("--checkpoints", default=None, help="directory holding <method>/ checkpoints (learned, RL)")
    p.add_argument("--scenario", default="none", help="none, or payload (distal mass x1.5 at half time)")
    p.add_argument("--bandwidth", type=float, default=5.0, help="error-dynamics bandwidth in rad/s (default 5)")
    p.add_argument("--forgetting", type=float, default=0.995, help="RLS forgetting factor (default 0.995)")
    p.add_argument("--seed", type=int, default=None, help="seed of episode 0 (default: fixed per split)")
    p.add_argument("--jobs", type=int, default=2, help="joblib worker processes (default 2)")
    p.add_argument("--backend", default="joblib", help="joblib, dask or serial (default joblib)")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address, e.g. tcp://127.0.0.1:8786")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=evaluate_command)

    p = sub.add_parser("train-rl", help="train a stable-baselines3 SAC or PPO tracking policy with domain randomisation")
    p.add_argument("--env", required=True, help="a registered id")
    p.add_argument("--algo", default="sac", help="sac or ppo (default sac)")
    p.add_argument("--steps", type=int, required=True, help="training env steps")
    p.add_argument("--out", required=True, help="output directory (model.zip, config.json)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episode-steps", type=int, default=200, help="training episode length (default 200)")
    p.set_defaults(func=train_rl_command)

    p = sub.add_parser("benchmark", help="the default suite: meta-train or reuse, evaluate every method on every env and split")
    p.add_argument("--out", default="runs/benchmark", help="output directory (default runs/benchmark; reruns reuse it)")
    p.add_argument("--episodes", type=int, default=20, help="episodes per method, env and split (default 20)")
    p.add_argument("--rl-steps", type=int, default=None, help="SAC training steps per env (default: the suite's budget)")
    p.add_argument("--quick", action="store_true", help="tiny budgets (a smoke test, not a benchmark)")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--shots-per-rank", type=float, default=1.0,
                   help="adaptation shots K = f x r, r the true rank (default 1: K = r)")
    p.set_defaults(func=benchmark_command)


def evaluate_command(args: argparse.Namespace) -> int:
    from tldr_gym.evaluation import EvaluateConfig, evaluate

    cfg = EvaluateConfig(
        env_id=args.env, methods=args.methods, out=args.out, episodes=args.episodes, split=args.split,
        shots=args.shots, sweep=list(args.sweep), scenario=args.scenario, checkpoints=args.checkpoints,
        bandwidth=args.bandwidth, forgetting=args.forgetting, seed=args.seed, n_jobs=args.jobs,
        backend=args.backend, scheduler=args.scheduler, progress=not args.no_progress,
    )
    doc = evaluate(cfg)
    print(doc["table"])
    print(f"\n{doc['ran']} episodes run, {doc['skipped']} reused; wrote {args.out}/tracking.json, tracking.md, "
          "tracking_error.png, rmse_distribution.png" + (", shots_sweep.png" if args.sweep else ""))
    return 0


def train_rl_command(args: argparse.Namespace) -> int:
    from tldr_gym.evaluation.rl import RLConfig, train_rl

    meta = train_rl(RLConfig(args.env, args.algo, args.steps, args.out, args.seed, args.episode_steps))
    print(f"trained {args.algo} on {args.env} for {args.steps} steps in {meta['wall_time']:.1f} s "
          f"({meta['steps_per_second']:.0f} steps/s); wrote {args.out}/model.zip")
    return 0


def benchmark_command(args: argparse.Namespace) -> int:
    from tldr_gym.evaluation.suite import SuiteConfig, run_suite

    run_suite(SuiteConfig(out=args.out, episodes=args.episodes, rl_steps=args.rl_steps, quick=args.quick,
                          n_jobs=args.jobs, shots_per_rank=args.shots_per_rank))
    return 0
