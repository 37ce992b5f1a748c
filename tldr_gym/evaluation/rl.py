"""stable-baselines3 baselines trained with domain randomisation over the training split.

Every training episode draws new physical parameters and a new reference from the env's
``train`` split (the env's own seeded reset), so the policy must track across the whole
training box without seeing the parameters. Training episodes are truncated at
``episode_steps`` (shorter than the 1000-step evaluation episodes: more resets, more
parameter draws per step budget). The checkpoint is ``DIR/model.zip`` plus ``DIR/config.json``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

RL_ALGOS = ("sac", "ppo")


@dataclass
class RLConfig:
    """One ``tldr-gym train-rl`` run (saved beside the model)."""

    env_id: str
    """a registered env id"""
    algo: str
    """"sac" or "ppo\""""
    steps: int
    """environment steps of training"""
    out: str
    """output directory"""
    seed: int = 0
    """seed of the policy initialisation and of the env's parameter draws"""
    episode_steps: int = 200
    """training episodes are truncated after this many steps"""
    n_envs: int = 4
    """parallel envs for PPO (SyncVectorEnv-style DummyVecEnv); SAC uses one"""
    learning_starts: int = 1000
    """SAC: random steps before the first update"""


def _make_env(env_id: str, episode_steps: int):
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor

    import tldr_gym  # noqa: F401

    def thunk():
        return Monitor(gym.make(env_id, split="train", max_episode_steps=episode_steps))

    return thunk


def train_rl(cfg: RLConfig, progress: bool = True) -> dict[str, Any]:
    """Train and save; returns the config with the wall time."""
    import stable_baselines3 as sb3
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv
    from tqdm.auto import tqdm

    from tldr_gym.envs import env_class

    env_class(cfg.env_id)
    if cfg.algo not in RL_ALGOS:
        raise ValueError(f"unknown algorithm {cfg.algo!r}; valid algorithms are {', '.join(RL_ALGOS)}")
    if not (isinstance(cfg.steps, int) and cfg.steps >= 1):
        raise ValueError(f"steps = {cfg.steps!r} is invalid; valid range is integers >= 1")
    torch.set_num_threads(1)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    n_envs = cfg.n_envs if cfg.algo == "ppo" else 1
    venv = DummyVecEnv([_make_env(cfg.env_id, cfg.episode_steps) for _ in range(n_envs)])
    venv.seed(cfg.seed)
    if cfg.algo == "sac":
        model = sb3.SAC("MlpPolicy", venv, seed=cfg.seed, device="cpu", verbose=0,
                        learning_starts=min(cfg.learning_starts, max(cfg.steps // 2, 1)))
    else:
        n_steps = max(16, min(512, cfg.steps // n_envs) // 16 * 16)  # n_steps * n_envs divisible by 64
        model = sb3.PPO("MlpPolicy", venv, seed=cfg.seed, device="cpu", verbose=0, n_steps=n_steps,
                        batch_size=64)

    class Bar(BaseCallback):
        def __init__(self):
            super().__init__()
            self.bar = tqdm(total=cfg.steps, desc=f"train-rl {cfg.algo} {cfg.env_id}", disable=not progress, leave=False)

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    t0 = time.perf_counter()
    model.learn(total_timesteps=cfg.steps, callback=Bar())
    wall = time.perf_counter() - t0
    model.save(str(out / "model.zip"))
    meta = {**asdict(cfg), "wall_time": wall, "steps_per_second": cfg.steps / wall}
    (out / "config.json").write_text(json.dumps(meta, indent=1))
    venv.close()
    return meta
