"""``tldr-gym evaluate``, ``tldr-gym train-rl`` and ``tldr-gym benchmark``: the closed-loop benchmark."""

from __future__ import annotations

import argparse


def add_commands(sub: argparse._SubParsersAction) -> None:
    from tldr_gym.benchmark.suite import SuiteConfig
    from tldr_gym.cli.options import add_episode_fields, add_field, optional_int
    from tldr_gym.envs import env_ids
    from tldr_gym.evaluation.harness import BACKENDS, EvaluateConfig
    from tldr_gym.physics.parameters import SPLITS
    from tldr_gym.policies.methods import method_names
    from tldr_gym.training.rl import RLConfig

    E = EvaluateConfig
    p = sub.add_parser("evaluate", help="run control methods on the same seeded episodes and report tracking RMSE")
    add_field(p, E, "env_id", "--env", required=True, help=f"a registered id: {', '.join(env_ids())}")
    add_field(p, E, "methods", nargs="+", required=True, metavar="M", help=f"any of: {' '.join(method_names())}")
    add_field(p, E, "episodes")
    add_field(p, E, "split", help=f"parameter split: {', '.join(SPLITS)} (default test)")
    add_field(p, E, "shots", type=int, help="adaptation shots K (default K = r, r the env's true rank)")
    add_field(p, E, "sweep", type=int, nargs="*", metavar="K")
    add_field(
        p,
        E,
        "out",
        required=True,
        help="output directory, one configuration's: rerun to resume or to add methods, episodes or sweep "
        "values; another configuration is refused (--overwrite replaces it)",
    )
    add_field(
        p,
        E,
        "checkpoints",
        help="directory holding <method>/ checkpoints (learned and RL methods), or "
        "'pretrained': the models shipped with tldr-gym",
    )
    add_episode_fields(p, E)
    add_field(p, E, "seed", type=int, help="seed of episode 0 (default: fixed per split)")
    add_field(p, E, "n_jobs", "--jobs")
    add_field(p, E, "backend", help=f"{', '.join(BACKENDS)} (default joblib)")
    add_field(
        p,
        E,
        "scheduler",
        help="Dask scheduler address, e.g. tcp://127.0.0.1:8786 (trusted clusters only: "
        "Dask's transport unpickles what it receives)",
    )
    add_field(p, E, "batch_size", type=int)
    add_field(p, E, "overwrite", action="store_true")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=evaluate_command)

    R = RLConfig
    p = sub.add_parser(
        "train-rl", help="train a stable-baselines3 SAC or PPO tracking policy with domain randomisation"
    )
    add_field(p, R, "env_id", "--env", required=True, help=f"a registered id: {', '.join(env_ids())}")
    add_field(p, R, "algo")
    add_field(p, R, "residual", action="store_true")
    add_field(p, R, "steps", type=int, required=True)
    add_field(p, R, "out", required=True, help="output directory (policy.safetensors, config.json)")
    add_field(p, R, "seed")
    add_field(p, R, "history")
    add_field(p, R, "action_fraction", type=float)
    add_field(p, R, "episode_steps")
    add_field(p, R, "reward_scale", type=float)
    add_field(p, R, "eval_every", type=optional_int, metavar="N|none")
    add_field(p, R, "eval_episodes")
    add_field(p, R, "patience", type=optional_int, metavar="N|none")
    add_field(p, R, "plateau_tol")
    add_field(p, R, "overwrite", action="store_true")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=train_rl_command)

    p = sub.add_parser(
        "import-rl",
        help="convert your own stable-baselines3 .zip into a tldr-gym RL checkpoint (safetensors + JSON); "
        "the .zip is unpickled, so only with --trust-pickle",
    )
    p.add_argument("zip", help="the stable-baselines3 .zip (trained on tldr_gym.policies.rl.RLObservation)")
    add_field(p, R, "env_id", "--env", required=True, help=f"a registered id: {', '.join(env_ids())}")
    p.add_argument("--method", default="sac", help="sac, sac-residual, ppo or ppo-residual (default sac)")
    add_field(p, R, "history")
    add_field(p, R, "action_fraction", type=float)
    add_field(p, R, "out", required=True, help="output directory (policy.safetensors, config.json)")
    p.add_argument(
        "--trust-pickle",
        action="store_true",
        help="the .zip is yours or from someone you trust: loading it runs cloudpickle, which can run code",
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace a policy in --out (without it only this file's import is)"
    )
    p.set_defaults(func=import_rl_command)

    S = SuiteConfig
    p = sub.add_parser(
        "benchmark", help="the default suite: meta-train or reuse, evaluate every method on every env and split"
    )
    add_field(p, S, "out")
    add_field(p, S, "episodes")
    add_field(p, S, "rl_steps", type=int)
    add_field(p, S, "retrain_rl", action="store_true")
    add_field(p, S, "quick", action="store_true")
    add_field(p, S, "n_jobs", "--jobs")
    add_field(
        p, S, "backend", help="joblib, dask, serial: where the data, training and evaluation jobs run (default joblib)"
    )
    add_field(
        p,
        S,
        "scheduler",
        help="the Dask scheduler's address with --backend dask, e.g. tcp://127.0.0.1:8786 "
        "(trusted clusters only: Dask's transport unpickles what it receives)",
    )
    add_field(p, S, "shots_per_rank")
    add_field(p, S, "batch_size", type=int)
    add_field(p, S, "references", nargs="+", metavar="FAMILY")
    add_field(p, S, "seeds")
    add_field(p, S, "envs", nargs="+", metavar="ID", help=f"envs of the suite (default all: {', '.join(env_ids())})")
    add_field(p, S, "sensing", nargs="+", metavar="MODE")
    add_field(p, S, "scenarios", nargs="*", metavar="SCENARIO")
    add_field(p, S, "overwrite", action="store_true")
    p.set_defaults(func=benchmark_command)


def evaluate_command(args: argparse.Namespace) -> int:
    from tldr_gym.cli.options import config_kwargs
    from tldr_gym.evaluation import EvaluateConfig, evaluate

    cfg = EvaluateConfig(**config_kwargs(args, EvaluateConfig), progress=not args.no_progress)
    doc = evaluate(cfg)
    print(doc["table"])
    wrote = (
        f"wrote {args.out}/tracking.json, tracking.md, tracking_error.png, rmse_distribution.png"
        + (", shots_sweep.png" if args.sweep else "")
        if doc["wrote"]
        else f"{args.out} is read-only: reported, nothing written"
    )
    print(f"\n{doc['ran']} episodes run, {doc['skipped']} reused; {wrote}")
    return 0


def train_rl_command(args: argparse.Namespace) -> int:
    from tldr_gym.cli.options import config_kwargs
    from tldr_gym.training.rl import RLConfig, train_rl

    meta = train_rl(RLConfig(**config_kwargs(args, RLConfig)), progress=not args.no_progress)
    if meta.get("reused"):
        print(f"reused {args.out}: it holds a policy trained with this config (--overwrite retrains it)")
        return 0
    best = meta["selected_median_steady_rmse"]
    print(
        f"trained {meta['method']} on {args.env_id} for {meta['steps_trained']} steps ({meta['stopped']}) in "
        f"{meta['wall_time']:.1f} s ({meta['steps_per_second']:.0f} steps/s)"
        + (
            f"; best median validation steady RMSE {best:.3e} at step {meta['selected_step']}"
            if best is not None
            else ""
        )
        + f"; wrote {args.out}/policy.safetensors"
    )
    return 0


def import_rl_command(args: argparse.Namespace) -> int:
    from tldr_gym.training.rl import import_sb3_zip

    out = import_sb3_zip(
        args.zip,
        args.out,
        args.env_id,
        args.method,
        args.history,
        args.action_fraction,
        trust_pickle=args.trust_pickle,
        overwrite=args.overwrite,
    )
    print(f"wrote {out}/policy.safetensors and {out}/config.json")
    return 0


def benchmark_command(args: argparse.Namespace) -> int:
    from tldr_gym.benchmark.suite import SuiteConfig, run_suite
    from tldr_gym.cli.options import config_kwargs

    run_suite(SuiteConfig(**config_kwargs(args, SuiteConfig)))
    return 0
