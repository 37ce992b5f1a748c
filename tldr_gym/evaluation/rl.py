"""stable-baselines3 baselines trained with domain randomisation over the training split.

Every training episode draws new physical parameters and a new reference from the env's
``train`` split (the env's own seeded reset), so the policy must track across the whole
training box without seeing the parameters. Training episodes are truncated at
``episode_steps`` (shorter than the 1000-step evaluation episodes: more resets, more
parameter draws per step budget).

The checkpoint is plain data: the policy's weights in ``DIR/policy.safetensors`` and
``DIR/config.json`` (the algorithm, the env, the policy's constructor arguments and the
checksum of the weights). Loading rebuilds the policy from them; nothing is unpickled, so a
crafted file cannot run code (stable-baselines3's own ``.zip`` files pickle their entries and
are not read here).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from tldr_gym.defaults import DEFAULTS

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.sac.policies import SACPolicy

RL_ALGOS = ("sac", "ppo")
RL_FORMAT = "tldr-gym-rl/1"
WEIGHTS_FILE = "policy.safetensors"
CONFIG_FILE = "config.json"


@dataclass
class RLConfig:
    """One ``tldr-gym train-rl`` run (saved beside the model)."""

    env_id: str
    """a registered env id"""
    steps: int
    """environment steps of training"""
    out: str
    """output directory"""
    algo: str = "sac"
    """"sac" or "ppo\""""
    seed: int = DEFAULTS.seed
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
    from tldr_gym.evaluation.harness import check_output_dir

    check_output_dir(cfg.out)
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
    model: BaseAlgorithm
    if cfg.algo == "sac":
        model = sb3.SAC(
            "MlpPolicy",
            venv,
            seed=cfg.seed,
            device="cpu",
            verbose=0,
            learning_starts=min(cfg.learning_starts, max(cfg.steps // 2, 1)),
        )
    else:
        n_steps = max(16, min(512, cfg.steps // n_envs) // 16 * 16)  # n_steps * n_envs divisible by 64
        model = sb3.PPO("MlpPolicy", venv, seed=cfg.seed, device="cpu", verbose=0, n_steps=n_steps, batch_size=64)

    class Bar(BaseCallback):
        def __init__(self):
            super().__init__()
            self.bar = tqdm(
                total=cfg.steps, desc=f"train-rl {cfg.algo} {cfg.env_id}", disable=not progress, leave=False
            )

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    t0 = time.perf_counter()
    model.learn(total_timesteps=cfg.steps, callback=Bar())
    wall = time.perf_counter() - t0
    meta = {**asdict(cfg), "wall_time": wall, "steps_per_second": cfg.steps / wall}
    save_policy(model, out, cfg.env_id, cfg.algo, meta)
    venv.close()
    return meta


def save_policy(model: Any, directory: Path, env_id: str, algo: str, info: dict[str, Any]) -> Path:
    """``DIR/policy.safetensors`` (the policy's weights) and ``DIR/config.json``."""
    from safetensors.torch import save_file

    kwargs = dict(model.policy_kwargs)
    try:
        json.dumps(kwargs)
    except TypeError:
        raise ValueError(f"policy_kwargs {kwargs!r} are not plain data; a checkpoint cannot hold them") from None
    tensors = {k: v.detach().cpu().contiguous().clone() for k, v in model.policy.state_dict().items()}
    save_file(tensors, str(directory / WEIGHTS_FILE), metadata={"format": RL_FORMAT})
    header = {
        "format": RL_FORMAT,
        "method": algo,
        "env_id": env_id,
        "policy_kwargs": kwargs,
        "weights_sha256": hashlib.sha256((directory / WEIGHTS_FILE).read_bytes()).hexdigest(),
        "training": info,
    }
    (directory / CONFIG_FILE).write_text(json.dumps(header, indent=1, sort_keys=True) + "\n")
    return directory


def _header(path: Path) -> dict[str, Any]:
    cfg = path / CONFIG_FILE
    try:
        header = json.loads(cfg.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"malformed RL checkpoint config {cfg}: {exc}") from None
    if not isinstance(header, dict) or header.get("format") != RL_FORMAT:
        raise ValueError(
            f"{cfg} is not a tldr-gym RL checkpoint (format {RL_FORMAT!r}); retrain with tldr-gym train-rl"
        )
    return header


def check_rl_checkpoint(path: str | Path, algo: str, env_id: str) -> dict[str, Any]:
    """The checkpoint's header, validated: its algorithm, its env and the checksum of its weights."""
    path = Path(path)
    header = _header(path)
    if header.get("method") != algo:
        raise ValueError(f"checkpoint {path} holds method {header.get('method')!r}, asked for {algo!r}")
    if header.get("env_id") != env_id:
        raise ValueError(f"checkpoint {path} was trained on env {header.get('env_id')!r}, asked for {env_id!r}")
    weights = path / WEIGHTS_FILE
    if not weights.is_file():
        raise ValueError(f"RL checkpoint {path}: {WEIGHTS_FILE} is missing")
    if hashlib.sha256(weights.read_bytes()).hexdigest() != header.get("weights_sha256"):
        raise ValueError(f"RL checkpoint {path}: {WEIGHTS_FILE} does not match the checksum in {CONFIG_FILE}")
    return header


def load_policy(path: str | Path, env: Any) -> Any:
    """The stable-baselines3 policy saved in ``path``, rebuilt for ``env``'s spaces (no pickle)."""
    import stable_baselines3 as sb3
    from safetensors.torch import load_file

    path = Path(path)
    header = _header(path)
    algo = header.get("method")
    if algo not in RL_ALGOS:
        raise ValueError(f"RL checkpoint {path} holds unknown algorithm {algo!r}; valid algorithms are {RL_ALGOS}")
    algos: dict[str, type[BaseAlgorithm]] = {"sac": sb3.SAC, "ppo": sb3.PPO}
    # policy_aliases is typed type[BasePolicy]; MlpPolicy is SAC's or PPO's policy, built with an lr_schedule
    cls = cast("type[SACPolicy] | type[ActorCriticPolicy]", algos[algo].policy_aliases["MlpPolicy"])
    policy = cls(env.observation_space, env.action_space, lambda _: 0.0, **header.get("policy_kwargs", {}))
    try:
        policy.load_state_dict(load_file(str(path / WEIGHTS_FILE)))
    except (RuntimeError, OSError, ValueError) as exc:
        raise ValueError(f"RL checkpoint {path}: the weights do not fit the policy ({exc})") from None
    policy.set_training_mode(False)
    return policy
