"""Tracking under realistic sensing, one sensing element at a time, by how the models learn.

For each env, each sensor configuration (every element of ``sensing="realistic"`` off, then each
alone at its default level, then all of them) and each way the least-squares models learn from
the measurements (``savgol``: the Savitzky-Golay acceleration estimate, what they did before
issue 21; ``filtered``: filtered regression at ``DEFAULTS.filter_bandwidth``; ``filtered-L``: at
L rad/s), the median steady RMSE (rad) of ``--episodes`` seeded test episodes per method, run in
one batch through the harness's measured policies with the shipped pretrained models. Methods
that do not learn from transitions (oracle, nominal) and the gradient learners (which always
learn from the Savitzky-Golay estimate) run once per configuration. ``--estimate-noise`` runs the
least-squares models with ``DEFAULTS.estimate_noise`` on (their noise variance from each episode's
first rows instead of ``DEFAULTS.realistic_noise_var``).

    python benchmarks/realistic_sensing.py --out docs/results/control/realistic_sensing.json
    python benchmarks/realistic_sensing.py --envs tldr_gym/Acrobot-v0 --learning savgol filtered-5 filtered-20

``--feedback`` sweeps the error-dynamics bandwidth (rad/s; default realistic sensing's,
``DEFAULTS.realistic_bandwidth``) for every model-based method; with ``--split train
--first-seed 300000`` on validation episodes, how ``DEFAULTS.realistic_bandwidth`` was chosen:

    python benchmarks/realistic_sensing.py --configs "full realistic" --feedback 5 10 20 30 40 60 \
        --split train --first-seed 300000 --episodes 16 --learning filtered \
        --envs tldr_gym/Pendulum-v0 tldr_gym/TwoLinkArm-v0 tldr_gym/Acrobot-v0 \
        --methods oracle nominal regressor tldr-rb --out docs/results/control/realistic_bandwidth.json
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from provenance import provenance, write_results
from tqdm import tqdm

import tldr_gym  # noqa: F401  (registers the envs)
from tldr_gym.defaults import DEFAULTS, default_shots
from tldr_gym.envs import env_spec
from tldr_gym.envs.sensing import SensorModel
from tldr_gym.evaluation.loop import rollout_batch
from tldr_gym.evaluation.metrics import episode_metrics
from tldr_gym.policies.measured import MeasuredBatchedPolicy, transition_estimator
from tldr_gym.policies.methods import batched_policy, get_method

ENVS = ("tldr_gym/TwoLinkArm-v0", "tldr_gym/Acrobot-v0")
METHODS = ("oracle", "nominal", "regressor", "tldr", "tldr-rb")
LEAST_SQUARES = ("regressor", "tldr", "tldr-rb")
_ALL_OFF = {
    "encoder_bits": 32,
    "angle_noise": 0.0,
    "velocity_noise": 0.0,
    "torque_gain_error": 0.0,
    "torque_noise": 0.0,
}
_DEFAULT = SensorModel()
CONFIGS: dict[str, dict[str, Any]] = {
    "exact measurements": dict(_ALL_OFF),
    "encoder only": {**_ALL_OFF, "encoder_bits": _DEFAULT.encoder_bits, "angle_noise": _DEFAULT.angle_noise},
    "velocity noise only": {**_ALL_OFF, "velocity_noise": _DEFAULT.velocity_noise},
    "actuator gain error only": {**_ALL_OFF, "torque_gain_error": _DEFAULT.torque_gain_error},
    "torque noise only": {**_ALL_OFF, "torque_noise": _DEFAULT.torque_noise},
    "one-step delay only": {**_ALL_OFF, "actuation_delay": 1},
    "full realistic": {},
}


def learning_bandwidth(name: str) -> float | None:
    """The filter bandwidth of a ``--learning`` entry (None: Savitzky-Golay)."""
    if name == "savgol":
        return None
    if name == "filtered":
        return DEFAULTS.filter_bandwidth
    if name.startswith("filtered-"):
        try:
            return float(name.split("-", 1)[1])
        except ValueError:
            pass
    raise ValueError(f"--learning {name!r} is invalid; valid entries are savgol, filtered, filtered-L (L in rad/s)")


def run_cell(
    env_id: str,
    methods: list[str],
    levels: dict[str, Any],
    episodes: int,
    filter_bandwidth: float | None,
    feedback: float | None = None,
    split: str = "test",
    first_seed: int = 0,
) -> dict:
    """Median steady RMSE per method of one configuration (one vector env, one batch per method)."""
    object.__setattr__(DEFAULTS, "filter_bandwidth", filter_bandwidth)  # the builders read it when a policy is made
    spec = env_spec(env_id)
    envs = gym.make_vec(
        env_id,
        episodes,
        vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode.DISABLED,
        max_episode_steps=spec.max_episode_steps,
        split=split,
        sensing="realistic",
        **levels,
    )
    seeds = list(range(first_seed, first_seed + episodes))
    dt = envs.unwrapped.envs[0].unwrapped.dt
    shots = default_shots(spec.rank)
    out = {}
    for method in methods:
        # the harness's noise variance; the bandwidth None: realistic sensing's default
        policy = batched_policy(method, envs, seed=seeds, checkpoints="pretrained", bandwidth=feedback)
        ground_truth = get_method(method).needs == "ground_truth"
        measured = MeasuredBatchedPolicy(policy, transition_estimator(envs), ground_truth=ground_truth)
        episodes_run = rollout_batch(envs, measured, seeds, max_steps=spec.max_episode_steps)
        rmse = [
            episode_metrics(e["tracking_error"], e["applied_torque"], shots, spec.max_episode_steps, dt)["steady_rmse"]
            for e in episodes_run
        ]
        out[method] = float(np.median(rmse))
    envs.close()
    return out


def table(
    results: list[dict[str, Any]],
    env_id: str,
    methods: list[str],
    learning: list[str],
    configs: list[str],
    feedbacks: list[float | None],
) -> str:
    rows = [r for r in results if r["env"] == env_id]
    columns = [(m, None) for m in methods if m not in LEAST_SQUARES] + [
        (m, lr) for lr in learning for m in methods if m in LEAST_SQUARES
    ]
    head = " | ".join(m if lr is None else f"{m} {lr}" for m, lr in columns)
    lines = [f"| {env_id} | {head} |", "|---" + "|---:" * len(columns) + "|"]
    for config in configs:
        for fb in feedbacks:
            cells = []
            for m, lr in columns:
                hit = [
                    r
                    for r in rows
                    if r["config"] == config
                    and r["feedback"] == fb
                    and r["method"] == m
                    and (lr is None or r["learning"] == lr)
                ]
                cells.append(f"{hit[0]['steady_rmse']:.2e}" if hit else "-")
            label = config if len(feedbacks) == 1 else f"{config}, {fb if fb is not None else 'default'} rad/s"
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=list(ENVS))
    p.add_argument("--methods", nargs="+", default=list(METHODS))
    p.add_argument("--learning", nargs="+", default=["savgol", "filtered"])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    p.add_argument("--feedback", nargs="+", type=float, default=[None], help="error-dynamics bandwidths (rad/s)")
    p.add_argument("--split", default="test", choices=["train", "test", "ood"])
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--estimate-noise", action="store_true", help="the noise variance from each episode's rows")
    p.add_argument("--out", default=None, help="a .json file; the markdown table goes beside it (.md)")
    args = p.parse_args()
    if args.episodes < 1:
        p.error(f"--episodes {args.episodes} is invalid; valid range is >= 1")
    bandwidths = {name: learning_bandwidth(name) for name in args.learning}
    torch.set_num_threads(1)
    default_bandwidth = DEFAULTS.filter_bandwidth
    object.__setattr__(DEFAULTS, "estimate_noise", bool(args.estimate_noise))
    results: list[dict[str, Any]] = []
    cells = [(e, c, fb) for e in args.envs for c in args.configs for fb in args.feedback]
    t0 = time.perf_counter()
    try:
        for env_id, config, feedback in tqdm(cells, desc="configurations"):
            fixed = [m for m in args.methods if m not in LEAST_SQUARES]
            learners = [m for m in args.methods if m in LEAST_SQUARES]
            for name, bandwidth in bandwidths.items():
                methods = learners + (fixed if name == args.learning[0] else [])
                medians = run_cell(
                    env_id, methods, CONFIGS[config], args.episodes, bandwidth, feedback, args.split, args.first_seed
                )
                for method, rmse in medians.items():
                    learned = method in LEAST_SQUARES
                    results.append(
                        {
                            "env": env_id,
                            "config": config,
                            "feedback": feedback,
                            "method": method,
                            "learning": name if learned else None,
                            "steady_rmse": rmse,
                        }
                    )
    finally:
        object.__setattr__(DEFAULTS, "filter_bandwidth", default_bandwidth)
        object.__setattr__(DEFAULTS, "estimate_noise", False)
    text = "\n\n".join(table(results, e, args.methods, args.learning, args.configs, args.feedback) for e in args.envs)
    print(text)
    if args.out:
        doc = {
            **provenance(),
            "episodes": args.episodes,
            "split": args.split,
            "first_seed": args.first_seed,
            "feedback_default": DEFAULTS.realistic_bandwidth,
            "sensor_defaults": dataclasses.asdict(_DEFAULT),
            "filter_bandwidth_default": default_bandwidth,
            "estimate_noise": bool(args.estimate_noise),
            "wall_time_s": time.perf_counter() - t0,
            "results": results,
        }
        write_results(args.out, doc, text)


if __name__ == "__main__":
    main()
