"""stable-baselines3 baselines trained with domain randomisation over the training split.

Two policies per algorithm (:mod:`tldr_gym.policies.rl` says what they see and do):

- ``sac`` / ``ppo``: the history policy. Its observation is the env's (the state and the
  reference), the tracking errors, and the last ``H`` transitions (states, finite-difference
  accelerations, torques), what an adaptive controller gets; its action is the torque.
- ``sac-residual`` / ``ppo-residual``: the same observation; its action is a bounded correction
  (5 % of the torque limit) added to the nominal computed torque.

Every training episode draws new physical parameters and a new reference from the env's
``train`` split (the env's own seeded reset), so the policy must track across the whole training
box without being told the parameters. Training episodes are truncated at ``episode_steps``.
With ``eval_every`` set, training is scored every ``eval_every`` steps on the validation
episodes (the train split's seeds ``300000 + i``, the convention of
:mod:`tldr_gym.training.tuning`; 1000-step episodes, as the benchmark's): the median steady
RMSE of the deterministic policy, the learning curve (``learning_curve.csv``/``.png``). It stops
at the step budget or when the curve has flattened (``patience`` evaluations without a
``plateau_tol`` relative improvement of the best), and keeps the policy of its best evaluation.

The checkpoint is plain data (:mod:`tldr_gym.policies.rl_checkpoints`: the weights in
safetensors, the rest in a JSON header); nothing is unpickled, so a crafted file cannot run
code. A stable-baselines3 ``.zip`` runs ``cloudpickle.loads`` on load: it is never read by the
benchmark; :func:`import_sb3_zip` (``tldr-gym import-rl --trust-pickle``) converts a user's own
``.zip`` into this format, and refuses unless told that the file is trusted.
"""

from __future__ import annotations

import copy
import csv
import math
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tldr_gym.defaults import DEFAULTS
from tldr_gym.policies.rl import RLInterface
from tldr_gym.policies.rl_checkpoints import (
    CONFIG_FILE,
    RL_ALGOS,
    RL_FORMAT,
    WEIGHTS_FILE,
    method_name,
    save_policy,
    split_method,
)

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm

CURVE_FILE = "learning_curve.csv"
#: episode i of the validation set uses the train split's seed VALIDATION_SEED + i (as tuning's)
VALIDATION_SEED = 300_000


@dataclass
class RLConfig:
    """One ``tldr-gym train-rl`` run (saved beside the model)."""

    env_id: str
    """a registered env id"""
    steps: int
    """environment steps of training (the budget)"""
    out: str
    """output directory"""
    algo: str = "sac"
    """"sac" or "ppo\""""
    residual: bool = False
    """train the residual policy (a bounded correction of the nominal computed torque)"""
    history: int = 8
    """transitions of history in the policy's observation"""
    action_fraction: float | None = None
    """the action's range as a fraction of the torque limit (None: 0.05 residual, 0.5 otherwise)"""
    seed: int = DEFAULTS.seed
    """seed of the policy initialisation and of the env's parameter draws"""
    episode_steps: int = 500
    """training episodes are truncated after this many steps"""
    reward_scale: float | None = None
    """the env's reward times this in training (None: 100 residual, 10 otherwise: its per-step
    tracking cost is ~1e-3 at the nominal controller's error)"""
    net_arch: tuple[int, ...] = (128, 128)
    """hidden layers of the actor and of each critic"""
    gamma: float = 0.98
    """discount factor"""
    n_envs: int = 4
    """parallel envs for PPO (DummyVecEnv); SAC uses one"""
    learning_starts: int = 1000
    """SAC: random steps before the first update"""
    batch_size: int = 256
    """minibatch size of the gradient steps"""
    log_std_init: float = -1.0
    """PPO: initial log standard deviation of the actions (in the [-1, 1] action units)"""
    eval_every: int | None = None
    """score the policy on the validation episodes every this many steps (None: never; the
    final policy is saved)"""
    eval_episodes: int = 8
    """validation episodes per evaluation (train split, seeds 300000 + i)"""
    patience: int | None = 5
    """stop when the last this many evaluations improved the best by less than plateau_tol
    (None: train the whole budget)"""
    plateau_tol: float = 0.05
    """relative improvement of the best validation score that counts as progress"""
    extra: dict[str, Any] = field(default_factory=dict)
    """free-form notes saved with the config"""
    overwrite: bool = False
    """retrain and replace the policy in the output directory; without it a policy trained with the
    same config is reused, and one of another config (or another command's files) is refused"""

    @property
    def method(self) -> str:
        return method_name(self.algo, self.residual)

    def identity(self) -> dict[str, Any]:
        """The fields that define the trained policy (not where it goes, nor the notes)."""
        return _rl_identity(asdict(self))

    def interface(self) -> RLInterface:
        base = RLInterface.default(self.residual, self.history)
        return base if self.action_fraction is None else base.replace(action_fraction=self.action_fraction)

    def scale(self) -> float:
        return self.reward_scale if self.reward_scale is not None else (100.0 if self.residual else 10.0)

    def check(self) -> RLConfig:
        from tldr_gym.envs import env_class

        env_class(self.env_id)
        if self.algo not in RL_ALGOS:
            raise ValueError(f"unknown algorithm {self.algo!r}; valid algorithms are {', '.join(RL_ALGOS)}")
        for name, low in (("steps", 1), ("episode_steps", 1), ("n_envs", 1), ("eval_episodes", 1)):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= low):
                raise ValueError(f"{name} = {value!r} is invalid; valid range is integers >= {low}")
        for name in ("eval_every", "patience"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise ValueError(f"{name} = {value!r} is invalid; valid range is integers >= 1 or None")
        if not (0 < self.gamma <= 1):
            raise ValueError(f"gamma = {self.gamma!r} is invalid; valid range is (0, 1]")
        if not (math.isfinite(self.scale()) and self.scale() > 0):
            raise ValueError(f"reward_scale = {self.reward_scale!r} is invalid; valid range is (0, inf) or None")
        if not (self.net_arch and all(isinstance(w, int) and w >= 1 for w in self.net_arch)):
            raise ValueError(f"net_arch = {self.net_arch!r} is invalid; valid are non-empty tuples of integers >= 1")
        self.interface()  # validates history and action_fraction
        return self


def make_env(
    env_id: str, interface: RLInterface, episode_steps: int | None = None, reward_scale: float = 1.0, **kwargs: Any
) -> Any:
    """``env_id`` as the RL policy sees it (train split unless ``split`` is given)."""
    import gymnasium as gym

    import tldr_gym  # noqa: F401
    from tldr_gym.policies.rl import RLObservation

    kwargs.setdefault("split", "train")
    if episode_steps is not None:
        kwargs["max_episode_steps"] = episode_steps
    return RLObservation(gym.make(env_id, **kwargs), interface, reward_scale)


def validation_seeds(episodes: int) -> list[int]:
    return [VALIDATION_SEED + i for i in range(episodes)]


def validation_scores(policy: Any, interface: RLInterface, env_id: str, seeds: Sequence[int]) -> list[float]:
    """The steady RMSE (rad) of the deterministic ``policy`` (a stable-baselines3 policy over
    ``interface``) on the train split's episodes ``seeds``, run in one batch as the benchmark runs
    them."""
    import gymnasium as gym
    from gymnasium.vector import AutoresetMode

    from tldr_gym.envs import env_spec
    from tldr_gym.evaluation.loop import rollout_batch
    from tldr_gym.evaluation.metrics import episode_metrics
    from tldr_gym.policies.batched_learned import BatchedHistoryRLPolicy

    n_steps = env_spec(env_id).max_episode_steps
    envs = gym.make_vec(
        env_id,
        len(seeds),
        vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode.DISABLED,
        max_episode_steps=n_steps,
        split="train",
    )
    try:
        batch = BatchedHistoryRLPolicy(policy, interface, envs, len(seeds))
        episodes = rollout_batch(envs, batch, list(seeds), max_steps=n_steps)
        dt = float(envs.unwrapped.envs[0].unwrapped.dt)  # type: ignore[attr-defined]
    finally:
        envs.close()
    return [
        episode_metrics(ep["tracking_error"], ep["applied_torque"], 0, n_steps, dt)["steady_rmse"] for ep in episodes
    ]


def plot_curve(
    path: Path, rows: Sequence[dict[str, Any]], title: str, baselines: dict[str, float] | None = None
) -> Path:
    """The learning curve: median validation steady RMSE against environment steps."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 3.6))
    ax = fig.add_subplot()
    ax.plot([r["steps"] for r in rows], [r["median_steady_rmse"] for r in rows], "o-", ms=3, label="policy")
    for i, (name, value) in enumerate((baselines or {}).items()):
        ax.axhline(value, ls="--", color=f"C{i + 1}", lw=1, label=name)
    ax.set_yscale("log")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("median validation steady RMSE (rad)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    from tldr_gym.outputs import save_figure

    return save_figure(fig, path, dpi=110)


def _build_model(cfg: RLConfig, venv: Any) -> BaseAlgorithm:
    import stable_baselines3 as sb3

    policy_kwargs = {"net_arch": list(cfg.net_arch)}
    common = {"policy": "MlpPolicy", "env": venv, "seed": cfg.seed, "device": "cpu", "verbose": 0, "gamma": cfg.gamma}
    if cfg.algo == "sac":
        return sb3.SAC(
            **common,
            buffer_size=max(cfg.steps, 1),
            learning_starts=min(cfg.learning_starts, max(cfg.steps // 2, 1)),
            batch_size=cfg.batch_size,
            policy_kwargs=policy_kwargs,
        )
    n_steps = max(16, min(512, cfg.steps // cfg.n_envs) // 16 * 16)  # n_steps * n_envs divisible by 64
    return sb3.PPO(
        **common,
        n_steps=n_steps,
        batch_size=min(cfg.batch_size, n_steps * cfg.n_envs),
        policy_kwargs={**policy_kwargs, "log_std_init": cfg.log_std_init},
    )


#: what train-rl and import-rl write into their directory (``overwrite`` deletes these first)
RL_FILES = (CONFIG_FILE, WEIGHTS_FILE, CURVE_FILE, "learning_curve.png")


def _rl_identity(training: dict[str, Any]) -> dict[str, Any]:
    """:meth:`RLConfig.identity` of a saved policy's ``training`` record (fields an older record
    lacks take their defaults)."""
    from tldr_gym.outputs import plain

    defaults = asdict(RLConfig(env_id="", steps=0, out=""))
    return plain({k: training.get(k, v) for k, v in defaults.items() if k not in ("out", "extra", "overwrite")})


def claim_rl_directory(
    out: Path, overwrite: bool, wanted: dict[str, Any], what: str = "a policy"
) -> dict[str, Any] | None:
    """The header of the policy in ``out`` when it has identity ``wanted`` (reuse it), else None
    (train or import into ``out``: it holds no policy, or ``overwrite`` deleted its files). A
    policy of another identity, or another command's files, raises ``ValueError`` naming what differs."""
    from tldr_gym.outputs import HINT, check_same, clean_temporaries, clear, present, read_json

    clean_temporaries(out)
    clean_temporaries(Path(os.path.abspath(out)).parent)  # a swap cut short puts the old policy back
    if overwrite:
        clear(out, RL_FILES)
        return None
    if not present(out, RL_FILES):
        return None
    header = read_json(out / CONFIG_FILE)
    if not (isinstance(header, dict) and header.get("format") == RL_FORMAT and (out / WEIGHTS_FILE).is_file()):
        raise ValueError(f"--out {out} holds files that are not a tldr-gym RL policy; {HINT}")
    training = header.get("training") or {}
    held = {"imported_from": training["imported_from"]} if "imported_from" in training else _rl_identity(training)
    held.update(method=header.get("method"), env_id=header.get("env_id"))
    if "interface" in wanted:
        held["interface"] = header.get("interface")
    check_same(out, what, held, wanted)
    return header


def train_rl(cfg: RLConfig, progress: bool = True) -> dict[str, Any]:
    """Train (to the budget or the plateau) and save; returns the training record (wall time,
    steps, the learning curve). A policy in ``cfg.out`` trained with the same config is reused
    (its record returned, ``"reused": True``); one of another config is refused unless
    ``cfg.overwrite``."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv
    from tqdm.auto import tqdm

    from tldr_gym.evaluation.harness import check_output_dir

    cfg.check()
    check_output_dir(cfg.out)
    out = Path(cfg.out)
    held = claim_rl_directory(out, cfg.overwrite, {**cfg.identity(), "method": cfg.method, "env_id": cfg.env_id})
    if held is not None:
        return {**held["training"], "reused": True, "curve": read_curve(out)}
    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    interface = cfg.interface()
    n_envs = cfg.n_envs if cfg.algo == "ppo" else 1

    def thunk() -> Any:
        return Monitor(make_env(cfg.env_id, interface, cfg.episode_steps, cfg.scale()))

    venv = DummyVecEnv([thunk for _ in range(n_envs)])
    venv.seed(cfg.seed)
    model = _build_model(cfg, venv)
    seeds = validation_seeds(cfg.eval_episodes)
    curve: list[dict[str, Any]] = []
    best: dict[str, Any] = {}
    t0 = time.perf_counter()
    eval_time = 0.0

    def evaluate_now(steps: int) -> bool:
        """Score the current policy; False when the curve has flattened."""
        nonlocal eval_time
        t = time.perf_counter()
        scores = validation_scores(model.policy, interface, cfg.env_id, seeds)
        model.policy.set_training_mode(False)
        eval_time += time.perf_counter() - t
        median = float(np.median(scores))
        curve.append(
            {
                "steps": steps,
                "wall_time": time.perf_counter() - t0,
                "median_steady_rmse": median,
                "mean_steady_rmse": float(np.mean(scores)),
            }
        )
        write_curve(out, curve, f"{cfg.method} on {cfg.env_id}", plot=False)  # progress, readable mid-run
        if not best or median < best["median_steady_rmse"]:
            best.update(
                steps=steps,
                median_steady_rmse=median,
                state=copy.deepcopy(model.policy.state_dict()),
            )
        if cfg.patience is None or len(curve) <= cfg.patience:
            return True
        before = min(r["median_steady_rmse"] for r in curve[: -cfg.patience])
        recent = min(r["median_steady_rmse"] for r in curve[-cfg.patience :])
        return recent < (1 - cfg.plateau_tol) * before

    class Loop(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.bar = tqdm(
                total=cfg.steps, desc=f"train-rl {cfg.method} {cfg.env_id}", disable=not progress, leave=False
            )
            self.next_eval = cfg.eval_every
            self.stopped_at: int | None = None

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs)
            if self.next_eval is not None and self.num_timesteps >= self.next_eval:
                self.next_eval += cfg.eval_every or 0
                if not evaluate_now(self.num_timesteps):
                    self.stopped_at = self.num_timesteps
                    return False
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    loop = Loop()
    if cfg.eval_every is not None:
        evaluate_now(0)
    model.learn(total_timesteps=cfg.steps, callback=loop)
    wall = time.perf_counter() - t0
    trained = int(model.num_timesteps)
    if cfg.eval_every is not None and (not curve or curve[-1]["steps"] != trained):
        evaluate_now(trained)
    if best:
        model.policy.load_state_dict(best["state"])
    meta: dict[str, Any] = {
        **asdict(cfg),
        "net_arch": list(cfg.net_arch),
        "method": cfg.method,
        "reward_scale_used": cfg.scale(),
        "steps_trained": trained,
        "stopped": "plateau" if loop.stopped_at is not None else "budget",
        "selected_step": best.get("steps", trained),
        "selected_median_steady_rmse": best.get("median_steady_rmse"),
        "wall_time": wall,
        "eval_wall_time": eval_time,
        "steps_per_second": trained / max(wall - eval_time, 1e-9),
        "validation_seeds": seeds if cfg.eval_every is not None else [],
    }
    save_policy(model, out, cfg.env_id, cfg.method, interface, meta)
    if curve:
        write_curve(out, curve, f"{cfg.method} on {cfg.env_id}")
    meta["curve"] = curve
    venv.close()
    return meta


def write_curve(
    out: Path,
    curve: Sequence[dict[str, Any]],
    title: str,
    baselines: dict[str, float] | None = None,
    plot: bool = True,
) -> None:
    """``out/learning_curve.csv`` (and ``.png``)."""
    from tldr_gym.outputs import write_csv

    write_csv(out / CURVE_FILE, list(curve[0]), ([row.get(k, "") for k in curve[0]] for row in curve))
    if plot:
        plot_curve(out / "learning_curve.png", curve, title, baselines)


def read_curve(out: Path) -> list[dict[str, float]]:
    """The learning curve :func:`write_curve` wrote in ``out`` (empty when there is none)."""
    path = out / CURVE_FILE
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def import_sb3_zip(
    zip_path: str | Path,
    out: str | Path,
    env_id: str,
    method: str = "sac",
    history: int = 8,
    action_fraction: float | None = None,
    trust_pickle: bool = False,
    overwrite: bool = False,
) -> Path:
    """Convert a user's own stable-baselines3 ``.zip`` (a policy trained on
    :class:`~tldr_gym.policies.rl.RLObservation` of ``env_id`` with this interface) into a
    checkpoint of this package (safetensors + JSON) in ``out``.

    Loading a ``.zip`` runs ``cloudpickle.loads`` on its entries: a crafted file runs code. It is
    refused unless ``trust_pickle`` is True (the file is yours, or from someone you trust); the
    checkpoint written then never needs pickle again. A policy already in ``out`` is refused
    unless it is this file's import (which is redone) or ``overwrite``."""
    zip_path = Path(zip_path)
    if not zip_path.is_file():
        raise ValueError(f"{zip_path} does not exist (or is not a file); give the stable-baselines3 .zip to import")
    if not trust_pickle:
        raise ValueError(
            f"{zip_path}: a stable-baselines3 .zip is unpickled on load, which can run code; it is refused. "
            "Pass trust_pickle=True (tldr-gym import-rl --trust-pickle) only for a file you trust"
        )
    import gymnasium as gym
    import stable_baselines3 as sb3

    import tldr_gym  # noqa: F401

    algo, residual = split_method(method)
    base = RLInterface.default(residual, history)
    interface = base if action_fraction is None else base.replace(action_fraction=action_fraction)
    from tldr_gym.evaluation.harness import check_output_dir

    check_output_dir(out)
    wanted = {"imported_from": str(zip_path), "method": method, "env_id": env_id, "interface": interface.to_json()}
    claim_rl_directory(Path(out), overwrite, wanted, "an imported policy")  # the same import is redone
    algos: dict[str, type[BaseAlgorithm]] = {"sac": sb3.SAC, "ppo": sb3.PPO}
    model = algos[algo].load(str(zip_path), device="cpu")
    env = gym.make(env_id)
    try:
        obs_space, act_space = interface.spaces(env)
    finally:
        env.close()
    if model.policy.observation_space.shape != obs_space.shape or model.policy.action_space.shape != act_space.shape:
        raise ValueError(
            f"{zip_path}: its policy's spaces {model.policy.observation_space.shape} -> "
            f"{model.policy.action_space.shape} are not {env_id}'s with interface {interface} "
            f"({obs_space.shape} -> {act_space.shape})"
        )
    model.policy.observation_space, model.policy.action_space = obs_space, act_space
    return save_policy(model, Path(out), env_id, method, interface, {"imported_from": str(zip_path)})
