"""``tldr-gym train | fewshot | identify | paper``: meta-learning experiments on the closed-form systems."""

from __future__ import annotations

import argparse
import json


def _systems() -> tuple[str, ...]:
    from tldr_gym.physics import SYSTEM_NAMES

    return SYSTEM_NAMES


def _learners() -> tuple[str, ...]:
    from tldr_gym.meta.registry import learner_names

    return learner_names()


STEPS_HELP = (
    "override the meta-training steps of the presets (TLDR's Adam steps) and cap the L-BFGS iterations "
    "at as many (a --set lbfgs_steps wins over the cap)"
)


#: ``--overwrite`` of ``train``
TRAIN_OVERWRITE = (
    "retrain and replace the checkpoint in --out; without it a checkpoint of the same method, env or system, "
    "seed and config is reused, and one of another is refused"
)


def _common(p: argparse.ArgumentParser, system_required: bool = True, overwrite_help: str | None = None) -> None:
    p.add_argument("--system", required=system_required, choices=_systems(), help="closed-form system")
    p.add_argument("--out", required=True, help="output directory (JSON, CSV, PNG, checkpoints, configs)")
    p.add_argument("--seed", type=int, default=0, help="seed of the data and initialisation")
    p.add_argument("--steps", type=int, default=None, help=STEPS_HELP)
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: fastest for these small nets)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help=overwrite_help
        or "replace the results of another configuration in --out on purpose (deleted first); without it "
        "they are refused (the same configuration is redone)",
    )


def _env_option(p: argparse.ArgumentParser, what: str) -> None:
    """``--env ID``, one of the registered env ids (listed after ``what`` in the help)."""
    from tldr_gym.envs import env_ids

    p.add_argument("--env", default=None, choices=env_ids(), metavar="ID", help=f"{what}: {', '.join(env_ids())}")


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="meta-train one learner, for an env (the benchmark's model) or on a closed-form "
        "system's training tasks, and write its checkpoint",
    )
    _common(p, system_required=False, overwrite_help=TRAIN_OVERWRITE)
    _env_option(p, "train exactly the model the benchmark uses for this env (its data and preset)")
    p.add_argument("--method", required=True, choices=_learners(), help="meta-learner")
    p.add_argument("--data", default=None, help="--env: the training-data cache (default OUT/training_data.npz)")
    p.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="FIELD=JSON",
        help="config overrides, e.g. --set hidden=[16,16] lr=0.003 (--system only: an --env model is the benchmark's)",
    )
    p.set_defaults(func=train)

    p = sub.add_parser(
        "fewshot",
        help="few-shot relative test MSE per method and shots (the paper's Figure 2; Figure 1 for the dipole)",
    )
    _common(p)
    p.add_argument(
        "--methods",
        nargs="+",
        default=None,
        choices=_learners(),
        metavar="M",
        help=f"meta-learners, any of {', '.join(_learners())} that applies to the system (has a preset for "
        "it); default: all of those (tldr-rb on the joint chains, not the dipole)",
    )
    p.add_argument("--shots", nargs="+", type=int, default=[1, 2, 3, 5, 10, 20, 50], help="support-set sizes")
    p.add_argument("--draws", type=int, default=5, help="random support sets per test task and shot count")
    p.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="METHOD.FIELD=JSON",
        help="config overrides per method, e.g. --set tldr.lbfgs_steps=0 maml.inner_lr=0.05",
    )
    p.set_defaults(func=fewshot)

    p = sub.add_parser(
        "identify",
        help="feature and parameter identification (the paper's Section 4): --system S, errors across "
        "training (its Figure 3); --env ID, on the env's model (a shipped or given checkpoint)",
    )
    _common(p, system_required=False)
    _env_option(p, "identify the task-linear model of this env instead")
    p.add_argument(
        "--known-tasks",
        nargs="+",
        default=None,
        metavar="S",
        help="training tasks whose true weights fit P, each setting reported, the first the headline: "
        "r (the paper's s = r), all, or a count >= r (drawn with --seed); default: r all",
    )
    p.add_argument("--every", type=int, default=250, help="--system: evaluate every this many training steps")
    p.add_argument(
        "--shots",
        type=int,
        default=None,
        help="shots per test task for identifying new tasks (default: 10 with --system, 100 transitions with --env)",
    )
    p.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="FIELD=JSON",
        help="--system: TLDR config overrides, e.g. --set lbfgs_steps=0",
    )
    p.add_argument(
        "--method", default="tldr", help="--env: the task-linear learner whose model is identified (default tldr)"
    )
    p.add_argument("--checkpoint", default=None, help="--env: a checkpoint directory (default: the shipped model)")
    p.add_argument("--draws", type=int, default=20, help="--env: draws of the known tasks for every s below all")
    p.add_argument("--test-tasks", type=int, default=20, help="--env: held-out tasks the parameters are read on")
    p.add_argument(
        "--data", default=None, help="--env: cache of the regenerated training data (default: a temporary file)"
    )
    p.set_defaults(func=identify)

    p = sub.add_parser("paper", help="regenerate Figures 1-3 for the dipole and the acrobot into --out")
    p.add_argument(
        "--out",
        default="runs/paper",
        help="output directory (default runs/paper; scripts/reproduce_paper.py writes docs/results)",
    )
    p.add_argument(
        "--systems", nargs="+", default=["dipole", "acrobot"], choices=_systems(), help="closed-form systems"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the data and initialisation")
    p.add_argument(
        "--quick",
        action="store_true",
        help="tiny budget (40 training steps, L-BFGS capped at 40, shots 1 2 3 5 10, one draw): every figure in "
        "about a minute, a smoke test of the pipeline, not results",
    )
    p.add_argument("--steps", type=int, default=None, help=STEPS_HELP)
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: fastest for these small nets)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    p.add_argument("--overwrite", action="store_true", help="replace the paper results in --out (deleted first)")
    p.set_defaults(func=paper)


def _setup(args) -> None:
    """Checks every command shares (before any work), then torch's thread count."""
    import torch

    from tldr_gym.evaluation.harness import check_output_dir

    if args.threads < 1:
        raise ValueError(f"--threads = {args.threads} is invalid; valid range is integers >= 1")
    if args.seed < 0:
        raise ValueError(f"--seed = {args.seed} is invalid; valid range is integers >= 0")
    for name in ("steps", "shots", "every", "draws"):
        value = getattr(args, name, None)
        if isinstance(value, int) and value < 1:
            raise ValueError(f"--{name} = {value} is invalid; valid range is integers >= 1")
    check_output_dir(args.out)
    torch.set_num_threads(args.threads)


def _overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--set expects FIELD=JSON, got {item!r}")
        key, value = item.split("=", 1)
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def train(args) -> int:
    if (args.env is None) == (args.system is None):
        raise ValueError("give exactly one of --env ID (the benchmark's model for an env) and --system S")
    _setup(args)
    from pathlib import Path

    from tldr_gym.evaluation.harness import check_output_dir

    check_output_dir(args.out)
    if args.env is not None:
        return train_env(args)
    from tldr_gym.meta import config_class
    from tldr_gym.meta.checkpoints import claim_checkpoint
    from tldr_gym.meta.validation import config_from_dict
    from tldr_gym.paper.experiments import learner_config, system_checkpoint_identity, train_learner

    overrides = _overrides(args.set)
    cfg = learner_config(args.system, args.method, overrides, args.steps)
    cfg.pop("rank", None)
    config_from_dict(config_class(args.method), {k: v for k, v in cfg.items()})  # validate before work
    wanted = system_checkpoint_identity(args.system, args.method, args.seed, overrides, args.steps)
    if claim_checkpoint(args.out, wanted, args.overwrite):
        print(f"reused {args.out}: it holds this checkpoint (--overwrite retrains it)")
        return 0
    learner, _ = train_learner(args.system, args.method, args.seed, not args.no_progress, overrides, args.steps)
    path = learner.save(Path(args.out), metadata={"system": args.system, "seed": args.seed})
    print(f"wrote {path}")
    return 0


def train_env(args) -> int:
    import time
    from pathlib import Path

    from tldr_gym.training.learners import train_for_env, training_spec

    if args.set:
        raise ValueError("--set applies to --system; an --env model is the benchmark's (its preset and data)")
    if args.steps is not None:
        raise ValueError("--steps applies to --system; an --env model is the benchmark's (its preset and data)")
    from tldr_gym.meta.checkpoints import claim_checkpoint

    spec = training_spec(args.env, args.method, seed=args.seed)
    out = Path(args.out)
    if claim_checkpoint(out, {"method": args.method, "env_id": args.env, "training": spec}, args.overwrite):
        print(f"reused {out}: it holds this checkpoint, trained with the same spec (--overwrite retrains it)")
        return 0
    data = Path(args.data) if args.data else out / "training_data.npz"
    print(f"training {args.method} for {args.env}: rank {spec['rank']}, config {spec['config']}", flush=True)
    t0 = time.perf_counter()
    r = train_for_env(spec, out, data, progress=not args.no_progress)
    print(f"wrote {out} in {time.perf_counter() - t0:.0f} s (data {r['data_time']:.0f} s, cached in {data})")
    return 0


def fewshot(args) -> int:
    _setup(args)
    from tldr_gym.paper.experiments import FewShotConfig, run_fewshot, summary_lines

    per_method: dict = {}
    for key, value in _overrides(args.set).items():
        method, dot, name = key.partition(".")
        if not dot or method not in _learners():
            raise ValueError(f"--set expects METHOD.FIELD=JSON with METHOD in {', '.join(_learners())}, got {key!r}")
        per_method.setdefault(method, {})[name] = value
    cfg = FewShotConfig(
        system=args.system,
        methods=None if args.methods is None else tuple(args.methods),
        shots=tuple(args.shots),
        draws=args.draws,
        seed=args.seed,
        steps=args.steps,
        overrides=per_method,
    )
    if args.draws < 1:
        raise ValueError(f"--draws = {args.draws} is invalid; valid range is integers >= 1")
    payload = run_fewshot(cfg, args.out, progress=not args.no_progress, overwrite=args.overwrite)
    print("\n".join(summary_lines(fewshot=payload)))
    print(f"wrote {args.out}/fewshot.json, fewshot.csv, fewshot.png")
    return 0


def _known_tasks(values: list[str] | None) -> tuple[int | str, ...] | None:
    if values is None:
        return None
    out: list[int | str] = []
    for v in values:
        if v in ("r", "all"):
            out.append(v)
        elif v.isdigit():
            out.append(int(v))
        else:
            raise ValueError(f"--known-tasks {v!r} is invalid; valid values are r, all or a count >= r")
    return tuple(out)


def identify(args) -> int:
    if (args.env is None) == (args.system is None):
        raise ValueError("give exactly one of --system S (the paper's Figure 3) and --env ID (the env's model)")
    known = _known_tasks(args.known_tasks)
    if args.env is not None:
        return identify_env(args, known)
    for name in ("method", "checkpoint", "data"):
        default = "tldr" if name == "method" else None
        if getattr(args, name) != default:
            raise ValueError(f"--{name} applies to --env; --system trains its own TLDR")
    _setup(args)
    from tldr_gym.paper.experiments import IdentifyConfig, run_identify, summary_lines

    if args.every < 1:
        raise ValueError(f"--every = {args.every} is invalid; valid range is integers >= 1")
    cfg = IdentifyConfig(
        system=args.system,
        seed=args.seed,
        every=args.every,
        shots=10 if args.shots is None else args.shots,
        steps=args.steps,
        overrides=_overrides(args.set),
        **({} if known is None else {"known_tasks": known}),
    )
    payload = run_identify(cfg, args.out, progress=not args.no_progress, overwrite=args.overwrite)
    print("\n".join(summary_lines(ident=payload)))
    print(f"wrote {args.out}/identification.json, identification.csv, identification.png")
    return 0


def identify_env(args, known: tuple[int | str, ...] | None) -> int:
    if args.set or args.steps is not None:
        raise ValueError("--set and --steps apply to --system; --env identifies a trained model")
    from tldr_gym.training.identification import EnvIdentifyConfig, check_config, run_env_identify

    cfg = EnvIdentifyConfig(
        env_id=args.env,
        method=args.method,
        checkpoint=args.checkpoint,
        draws=args.draws,
        seed=args.seed,
        test_tasks=args.test_tasks,
        shots=100 if args.shots is None else args.shots,
    )
    if known is not None:
        cfg.known_tasks = known
    check_config(cfg)  # before any work or output
    _setup(args)
    payload = run_env_identify(
        cfg, args.out, data_path=args.data, progress=not args.no_progress, overwrite=args.overwrite
    )
    for label, res in payload["settings"].items():
        errs = ", ".join(f"{n} {v['median']:.1e}" for n, v in res["test_relative_error_median"].items())
        print(
            f"{payload['env_id']} {payload['method']} s = {label} ({res['known_tasks']} tasks, {res['draws']} draws): "
            f"feature error {res['feature_error']['median']:.2e}; parameters: {errs}"
        )
    t = payload["target"]
    print(
        f"target: base parameters' relative error <= {t['relative_error']:g} from s = {t['setting']}: "
        f"measured {t['measured']:.2e}, {'met' if t['met'] else 'NOT met'}"
    )
    print(f"wrote {args.out}/identification.json, identification.csv, identification.png")
    return 0


def paper(args) -> int:
    _setup(args)
    from tldr_gym.paper.experiments import reproduce_paper

    summary = reproduce_paper(
        args.out,
        tuple(args.systems),
        seed=args.seed,
        progress=not args.no_progress,
        steps=args.steps,
        quick=args.quick,
        overwrite=args.overwrite,
    )
    seconds = sum(row["seconds"] for row in summary.values())
    dirs = ", ".join(f"{args.out}/{s}/" for s in summary)
    print(f"wrote {args.out}/summary.json, summary.md and {dirs} in {seconds:.0f} s")
    return 0
