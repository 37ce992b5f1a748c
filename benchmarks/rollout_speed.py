"""Microseconds per episode-step of whole closed-loop episodes: one at a time, in one batch, and raw mj_step.

For each env and method, the same ``--episodes`` seeded episodes of ``--steps`` steps run three ways
side by side in one process: ``sequential`` (N = 1) runs them one after another through
:func:`tldr_gym.evaluation.loop.rollout` with the per-episode policy
(:func:`~tldr_gym.policies.methods.make_policy`, built outside the clock, as the harness builds one
per episode); ``batched`` (N = episodes) runs them in lockstep through
:func:`tldr_gym.evaluation.loop.rollout_batch` with :func:`~tldr_gym.policies.methods.batched_policy`
on one :class:`~tldr_gym.envs.vector.TrackingVectorEnv`; ``mj_step`` writes stored controls and calls
``mujoco.mj_step`` on the episodes' own models, the floor. Each time covers env steps, ``act`` and
``observe`` (resets included); rounds go round-robin over the contenders so machine noise hits all
alike, and each contender's fastest round counts (on these shared machines a round is slowed by
the neighbours, never sped up: the minimum is the cost, and the ratios to ``mj_step`` compare
minima). ``ratio`` is sequential over batched (the batch's speed-up).
Learners and the PPO baselines are the shipped pretrained checkpoints (MAML, ANIL, CoDA adapt in
batches: their ``adapt_batch``). An RL method with no shipped policy (``sac``, ``sac-residual``) is
trained here with :func:`tldr_gym.training.rl.train_rl` for ``--rl-steps`` steps (default 2000)
into a temporary directory, outside the clock; a policy that little trained tracks badly, but its
cost per step is the trained one's (the same network).

    python benchmarks/rollout_speed.py --out docs/results/control/rollout_speed.json
    python benchmarks/rollout_speed.py --methods tldr maml sac --episodes 20 --steps 1000
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
import torch
from gymnasium.vector import AutoresetMode

import tldr_gym
from tldr_gym import pretrained
from tldr_gym.evaluation.loop import rollout, rollout_batch
from tldr_gym.policies.methods import batched_policy, check_methods, get_method, make_policy
from tldr_gym.policies.rl_checkpoints import RL_ALGOS
from tldr_gym.training.rl import RLConfig, train_rl

ENV_IDS = ("tldr_gym/TwoLinkArm-v0", "tldr_gym/Acrobot-v0")
METHODS = ("oracle", "regressor", "tldr", "tldr-rb", "maml", "anil", "coda", "ppo-residual")
#: the RL policies trained here (no SAC or PPO is shipped), outside the clock
RL_ROOT = Path(tempfile.mkdtemp(prefix="rollout_speed_rl_"))
RL_STEPS = 2000


def checkpoint(method: str, env_id: str, rl_steps: int = RL_STEPS) -> Path | None:
    if get_method(method).needs != "checkpoint":
        return None
    if (env_id, method) in pretrained.available():
        return pretrained.path(env_id, method)
    if method in RL_ALGOS:
        path = RL_ROOT / env_id.split("/")[-1] / method
        if not (path / "config.json").is_file():
            train_rl(RLConfig(env_id, rl_steps, str(path), algo=method), progress=False)
        return path
    return pretrained.path(env_id, method)


def vector_env(env_id: str, n: int) -> Any:
    return gym.make_vec(
        env_id,
        n,
        vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode.DISABLED,
        max_episode_steps=1000,
    )


def sequential_runner(env_id: str, method: str, seeds: list[int], steps: int, ck: Path | None) -> Callable[[], float]:
    env = gym.make(env_id)

    def run() -> float:
        policies = [make_policy(method, env, checkpoint=ck, score_model=True) for _ in seeds]
        start = time.perf_counter()
        for seed, policy in zip(seeds, policies):
            rollout(env, policy, seed=seed, max_steps=steps)
        return time.perf_counter() - start

    return run


def batched_runner(env_id: str, method: str, seeds: list[int], steps: int, ck: Path | None) -> Callable[[], float]:
    envs = vector_env(env_id, len(seeds))

    def run() -> float:
        policy = batched_policy(method, envs, checkpoint=ck, score_model=True)
        start = time.perf_counter()
        rollout_batch(envs, policy, seeds, max_steps=steps)
        return time.perf_counter() - start

    return run


def mj_step_runner(env_id: str, seeds: list[int], steps: int) -> Callable[[], float]:
    source = vector_env(env_id, len(seeds))
    source.reset(seed=seeds)
    limits = np.asarray(source.unwrapped.envs[0].torque_limits)
    actions = np.random.default_rng(0).uniform(-0.1 * limits, 0.1 * limits, (steps, len(seeds), len(limits)))
    models = [env.model for env in source.unwrapped.envs]  # the episodes' own parameters
    step = mujoco.mj_step

    def run() -> float:
        datas = []
        for env in source.unwrapped.envs:
            data = mujoco.MjData(env.model)
            data.qpos[:], data.qvel[:] = env.data.qpos, env.data.qvel
            datas.append(data)
        start = time.perf_counter()
        for i, (model, data) in enumerate(zip(models, datas)):  # episode by episode, as the sequential run
            for u in actions[:, i]:
                data.ctrl[:] = u
                step(model, data)
        return time.perf_counter() - start

    return run


def markdown_rows(cases: list[dict[str, Any]]) -> list[str]:
    """The table's rows, one per case; per env, the best method of each column in bold (the
    fewest microseconds and ratios to ``mj_step``, the largest batching speed-up; ``mj_step``
    itself is the floor, the same for every method, and not ranked)."""
    columns: list[tuple[Callable[[dict[str, Any]], float], Callable[..., float] | None, str]] = [
        (lambda c: c["sequential_us"], min, "{:.1f}"),
        (lambda c: c["batched_us"], min, "{:.1f}"),
        (lambda c: c["ratio"], max, "{:.1f}"),
        (lambda c: c["mj_step_us"], None, "{:.2f}"),
        (lambda c: c["sequential_us"] / c["mj_step_us"], min, "{:.0f}"),
        (lambda c: c["batched_us"] / c["mj_step_us"], min, "{:.1f}"),
    ]
    rows = []
    for c in cases:
        same_env = [d for d in cases if d["env"] == c["env"]]
        cells = []
        for value, best, fmt in columns:
            text = fmt.format(value(c))
            bold = best is not None and value(c) == best(value(d) for d in same_env)
            cells.append(f"**{text}**" if bold else text)
        rows.append(f"| {c['env'].split('/')[-1]} | {c['method']} | " + " | ".join(cells) + " |")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(ENV_IDS))
    parser.add_argument("--methods", nargs="+", default=list(METHODS), help="benchmark methods (default: %(default)s)")
    parser.add_argument("--rl-steps", type=int, default=RL_STEPS, help="training steps of the SAC/PPO policies")
    parser.add_argument("--episodes", type=int, default=20, help="episodes per case, N of the batch")
    parser.add_argument("--steps", type=int, default=1000, help="steps per episode")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None, help="write the cases to this .json file")
    args = parser.parse_args()
    if min(args.episodes, args.steps, args.rounds) < 1:
        parser.error(f"--episodes, --steps and --rounds must be >= 1, got {args.episodes}, {args.steps}, {args.rounds}")
    try:
        args.methods = check_methods(args.methods)
    except ValueError as exc:
        parser.error(str(exc))
    if args.rl_steps < 1:
        parser.error(f"--rl-steps must be >= 1, got {args.rl_steps}")
    if args.out is not None and args.out.suffix != ".json":
        parser.error(f"--out must name a .json file, got {str(args.out)!r}")
    warnings.filterwarnings("ignore")
    torch.set_num_threads(1)
    seeds = list(range(args.episodes))

    contenders: dict[tuple[str, str], Callable[[], float]] = {}
    for env_id in args.envs:
        contenders[env_id, "mj_step"] = mj_step_runner(env_id, seeds, args.steps)
        for method in args.methods:
            ck = checkpoint(method, env_id, args.rl_steps)
            contenders[env_id, f"{method}/sequential"] = sequential_runner(env_id, method, seeds, args.steps, ck)
            contenders[env_id, f"{method}/batched"] = batched_runner(env_id, method, seeds, args.steps, ck)
    times: dict[tuple[str, str], list[float]] = {key: [] for key in contenders}
    for r in range(args.rounds):
        for key, run in contenders.items():
            times[key].append(run())
        print(f"round {r + 1}/{args.rounds} done", flush=True)

    def us(env_id: str, name: str) -> float:
        return 1e6 * float(np.min(times[env_id, name])) / (args.episodes * args.steps)

    cases = []
    for env_id in args.envs:
        raw = us(env_id, "mj_step")
        for method in args.methods:
            seq, bat = us(env_id, f"{method}/sequential"), us(env_id, f"{method}/batched")
            cases.append(
                {
                    "env": env_id,
                    "method": method,
                    "episodes": args.episodes,
                    "steps": args.steps,
                    "sequential_us": round(seq, 3),
                    "batched_us": round(bat, 3),
                    "ratio": round(seq / bat, 3),
                    "mj_step_us": round(raw, 3),
                }
            )
    print(
        f"\nmicroseconds per episode-step, fastest of {args.rounds} rounds, {args.episodes} episodes x "
        f"{args.steps} steps (ratio: sequential / batched; x mj_step: per episode-step over raw mj_step)\n"
    )
    n = args.episodes
    print(f"| env | method | N = 1 (us) | N = {n} (us) | ratio | mj_step (us) | N = 1 x mj_step | batch x mj_step |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    print("\n".join(markdown_rows(cases)))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        meta = {
            "episodes": args.episodes,
            "steps": args.steps,
            "rounds": args.rounds,
            "rl_steps": args.rl_steps,
            "machine": platform.platform(),
            "processor": platform.processor(),
            "tldr_gym": getattr(tldr_gym, "__version__", None),
            "numpy": np.__version__,
            "mujoco": mujoco.__version__,
        }
        args.out.write_text(json.dumps({"cases": cases, "meta": meta}, indent=2) + "\n")
        print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
