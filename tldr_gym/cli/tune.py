"""``tldr-gym tune``: the hyper-parameter search every learned method gets (Optuna, resumable)."""

from __future__ import annotations

import argparse


def add_commands(sub: argparse._SubParsersAction) -> None:
    from tldr_gym.cli.options import add_field
    from tldr_gym.envs import env_ids
    from tldr_gym.training.tuning import TuneConfig, tunable_methods

    T = TuneConfig
    p = sub.add_parser(
        "tune",
        help="search a learned method's hyper-parameters for an env (Optuna TPE, scored closed loop on "
        "validation episodes; rerun to resume)",
    )
    add_field(p, T, "env_id", "--env", required=True, metavar="ID", help=f"a registered id: {', '.join(env_ids())}")
    add_field(p, T, "method", required=True, metavar="M", help=f"a learned method: {', '.join(tunable_methods())}")
    add_field(p, T, "trials", type=int, required=True, metavar="N")
    add_field(
        p,
        T,
        "out",
        required=True,
        metavar="DIR",
        help="output directory, one search's (e.g. runs/tuning/<env>/<method>): rerun to resume or extend it; "
        "another search there is refused (--overwrite replaces it)",
    )
    add_field(p, T, "episodes", metavar="E")
    add_field(p, T, "seed", metavar="S")
    add_field(p, T, "startup_trials")
    add_field(p, T, "max_steps", type=int)
    add_field(p, T, "quick", action="store_true")
    add_field(p, T, "preset", "--no-preset", action="store_false", help="do not train and validate the current preset")
    add_field(p, T, "overwrite", action="store_true")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--write-tuned",
        action="store_true",
        help="write the chosen config into the package's tuned configs (tldr_gym/training/tuned/<env>/<method>.json)",
    )
    p.set_defaults(func=tune_command)


def tune_command(args: argparse.Namespace) -> int:
    import optuna

    from tldr_gym.cli.options import config_kwargs
    from tldr_gym.training.tuned import write_tuned
    from tldr_gym.training.tuning import TuneConfig, tune, validate_config

    cfg = validate_config(TuneConfig(**config_kwargs(args, TuneConfig), progress=not args.no_progress))
    if args.write_tuned and cfg.quick:
        raise ValueError("--write-tuned with --quick: a smoke test's config is not a tuned config")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    best = tune(cfg)
    t = best["trials"]
    wall = best["wall_time"]
    print(
        f"{cfg.method} on {cfg.env_id}: {t['finished']} trials ({t['failed']} failed), "
        f"{wall['total']:.0f} s (trials {wall['trials']:.0f} s, data {wall['data']:.0f} s, "
        f"preset {wall['preset']:.0f} s)"
    )
    if "score" in best:
        print(
            f"best trial {best['trial']}: median steady RMSE {best['score']:.3g} rad "
            f"(its prior {best['prior_score']:.3g}), "
            f"trained {best['train_time']:.1f} s; params {best['params']}"
        )
    preset = best.get("preset")
    if preset is not None:
        print(
            f"current preset: {preset['score']:.3g} rad (its prior {preset['prior_score']:.3g})"
            if "score" in preset
            else f"current preset: failed ({preset['failure']})"
        )
    print(f"wrote {cfg.out}/best.json, trials.csv, tuning.png")
    if args.write_tuned:
        print(f"wrote {write_tuned(best)}")
    return 0
