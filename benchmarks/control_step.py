"""Cost of one control step (controller.act + model update) with the NumPy path vs the torch path.

A control step is what a real-time loop pays per tick: computed torque (or PFL) with the
adapted model, plus the RLS update on the last transition. TLDR's NumPy path is its exported
forward pass (``TLDR.features``); the torch path is the same network through
``TLDR.features_torch`` (tensor in, tensor out, as a torch-only deployment would run it).
MAML and CoDA predict through their own code. Reports microseconds per step (median of
repeats) and the headroom at 1 kHz.

    .venv/bin/python benchmarks/control_step.py [--checkpoints runs/benchmark/checkpoints] [--steps 2000]

Without checkpoints, a small TLDR is meta-trained on the spot (seconds).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def time_steps(env, policy, n_steps: int, repeats: int = 3) -> float:
    """Median over repeats of the mean cost (s) of act + observe, env time excluded."""
    costs = []
    for rep in range(repeats):
        obs, info = env.reset(seed=100 + rep)
        policy.reset(info)
        total = 0.0
        for _ in range(n_steps):
            t0 = time.perf_counter()
            action = policy.act(obs)
            t1 = time.perf_counter()
            obs, _, _, truncated, info = env.step(action)
            t2 = time.perf_counter()
            policy.observe(info)
            total += (t1 - t0) + (time.perf_counter() - t2)
            if truncated:
                obs, info = env.reset(seed=100 + rep)
                policy.reset(info)
        costs.append(total / n_steps)
    return float(np.median(costs))


def main() -> None:
    import gymnasium as gym
    import torch

    import tldr_gym  # noqa: F401
    from tldr_gym.controllers import tldr_model
    from tldr_gym.controllers.baselines import make_controller
    from tldr_gym.defaults import default_shots
    from tldr_gym.policies.methods import make_policy
    from tldr_gym.policies.policy import ControllerPolicy

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--checkpoints",
        type=Path,
        default=None,
        help="checkpoints root (<Env>/<method>), e.g. runs/benchmark/checkpoints or tldr_gym/pretrained",
    )
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument(
        "--out",
        type=Path,
        default=Path("benchmarks/results"),
        help="a directory (writes control_step.json in it) or a .json file",
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    for env_id in ("tldr_gym/Pendulum-v0", "tldr_gym/TwoLinkArm-v0", "tldr_gym/Acrobot-v0"):
        env = gym.make(env_id, split="test")
        shots = default_shots(env.unwrapped.system.rank)
        ck = args.checkpoints / env_id.split("/")[-1] if args.checkpoints else None
        if ck is None or not (ck / "tldr").exists():
            from tldr_gym.meta import make_learner
            from tldr_gym.training.transitions import env_tasks

            tasks = env_tasks(env_id, 6, 100, seed=0, rows="both")
            learner = make_learner(
                "tldr", tasks[0].x.shape[1], tasks[0].y.shape[1], env.unwrapped.system.rank, hidden=(32, 32), steps=200
            )
            learner.meta_train(tasks)
            ck_dir = Path("/tmp/tldr_gym_control_step") / env_id.split("/")[-1]
            learner.save(ck_dir / "tldr", metadata={"env_id": env_id})
            ck = ck_dir
        from tldr_gym.meta import load

        learner = load(ck / "tldr", method="tldr", env_id=env_id)
        result = {"env": env_id}
        for name in ("oracle", "regressor"):
            result[name] = time_steps(env, make_policy(name, env, shots), args.steps)
        numpy_model = tldr_model(learner, shots, 0.995)
        result["tldr_numpy"] = time_steps(env, ControllerPolicy(make_controller(env, numpy_model)), args.steps)

        def torch_features(x, _f=learner.features_torch):
            with torch.no_grad():
                return _f(torch.as_tensor(x, dtype=torch.float32)).double().numpy()

        torch_model = tldr_model(learner, shots, 0.995)
        torch_model.features = torch_features
        torch_model.predictor.features = torch_features
        result["tldr_torch"] = time_steps(env, ControllerPolicy(make_controller(env, torch_model)), args.steps)
        for m in ("maml", "coda"):
            if (ck / m).exists():
                result[m] = time_steps(env, make_policy(m, env, shots, checkpoints=ck), max(args.steps // 4, 200))
        rows.append(result)
        env.close()
    print("| env | " + " | ".join(k for k in rows[0] if k != "env") + " |")
    for r in rows:
        print(f"| {r['env']} | " + " | ".join(f"{1e6 * r[k]:.0f} us" for k in r if k != "env") + " |")
    print("\nmicroseconds per control step (act + model update, env step excluded); 1 kHz = 1000 us")
    target = args.out if args.out.suffix == ".json" else args.out / "control_step.json"
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
