"""Compile every control kernel ahead (``python -m tldr_gym.evaluation.warmup``, what ``make
install`` runs) by running what the benchmark runs for a few steps: the kernels are compiled for
the argument types they meet there (:mod:`tldr_gym.compiled` lists them and their cache state).
"""

from __future__ import annotations

import sys
import time

from tldr_gym import compiled
from tldr_gym.compiled import cold_kernels


def warm_up(progress: bool = True) -> float:
    """Compile every kernel with the argument types the benchmark uses: per env, a short episode
    under the regressor (computed torque / PFL + RLS), the shipped TLDR model (its NumPy network
    pass) and the shipped residual PPO policy (its float64 actor), then a batched evaluation of the
    same (the vector env, the batched laws and RLS, the model scores); and a tiny swing-up plan
    (the planner's backward pass). Returns the seconds it took."""
    import tempfile

    import gymnasium as gym

    from tldr_gym import pretrained
    from tldr_gym.envs import env_ids
    from tldr_gym.evaluation.harness import EvaluateConfig, evaluate
    from tldr_gym.evaluation.loop import rollout
    from tldr_gym.policies.methods import make_policy

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="tldr-gym-warm-up-") as tmp:
        shipped = pretrained.available()
        for env_id in env_ids():
            if progress:
                print(f"  {env_id}", flush=True)
            methods = ["regressor"] + [m for m in ("tldr", "ppo-residual") if (env_id, m) in shipped]
            env = gym.make(env_id)
            for method in methods:
                policy = make_policy(method, env, checkpoints=pretrained.ROOT / env_id.split("/")[-1])
                rollout(env, policy, seed=0, max_steps=20)
            env.close()
            out = f"{tmp}/{env_id.split('/')[-1]}"
            evaluate(
                EvaluateConfig(
                    env_id,
                    methods,
                    out,
                    episodes=2,
                    checkpoints=str(pretrained.ROOT / env_id.split("/")[-1]),
                    n_jobs=1,
                    batch_size=2,
                    progress=False,
                )
            )
        # the swing-up planner's backward pass: a few steps of a tiny plan on the acrobot
        from tldr_gym.controllers.swingup import PlanningOptions, swingup_controller
        from tldr_gym.evaluation.swingup import swingup_method_model

        env = gym.make("tldr_gym/AcrobotSwingup-v0")
        tiny = PlanningOptions(plan_steps=20, hold_steps=5, iterations=2, excite_steps=0)
        controller = swingup_controller(env, swingup_method_model("regressor", env), planning=tiny)
        obs, info = env.reset(seed=0)
        controller.reset(info)
        for _ in range(3):
            obs, *_, info = env.step(controller(obs))
            controller.observe(info)
        env.close()
    return time.perf_counter() - t0


def main() -> int:
    cold = cold_kernels()
    if not cold:
        print("tldr-gym: the control kernels are compiled (Numba's cache is warm)")
        return 0
    compiled._announced = True  # the line below says it
    print(f"tldr-gym: compiling {len(cold)} control kernels once (about 30 s; cached afterwards)", flush=True)
    seconds = warm_up()
    left = cold_kernels()
    print(f"tldr-gym: compiled in {seconds:.0f} s" + (f"; still not cached: {', '.join(left)}" if left else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
