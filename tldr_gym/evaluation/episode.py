"""One benchmark episode as a plain, picklable job (joblib workers and Dask both run it)."""

from __future__ import annotations

import dataclasses
import functools
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

SCENARIOS = ("none", "payload")
PAYLOAD_FACTOR = 1.5


def check_scenario(scenario: str) -> str:
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; valid scenarios are {', '.join(SCENARIOS)}")
    return scenario


@dataclass(frozen=True)
class EpisodeJob:
    """Everything that determines one episode's result (its identity for resuming)."""

    env_id: str
    split: str
    method: str
    episode: int
    seed: int
    shots: int
    scenario: str = "none"
    bandwidth: float = 5.0
    forgetting: float = 0.995
    checkpoints: str | None = None
    trace: bool = False
    """keep the per-step tracking error (for the time plot)"""

    def key(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("trace")
        return d

    def filename(self) -> str:
        return f"{self.method}_k{self.shots}_{self.scenario}_ep{self.episode:04d}.json"


def distal_mass_field(params: Any) -> str:
    return "mass2" if "mass2" in params.names() else "mass"


def apply_params(env: Any, params: Any) -> None:
    """Change a running tldr-gym env's physical parameters in place, keeping the state."""
    env.unwrapped.set_params(params)


@functools.lru_cache(maxsize=8)
def _env(env_id: str, split: str) -> Any:
    import gymnasium as gym

    import tldr_gym  # noqa: F401  (registers the ids)

    return gym.make(env_id, split=split)


def run_job(job: EpisodeJob) -> dict[str, Any]:
    """Run one episode; the result row of ``tracking.json`` (plus diagnostics)."""
    from tldr_gym.evaluation.methods import episode_metrics, make_policy

    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    env = _env(job.env_id, job.split)
    base = env.unwrapped
    policy = make_policy(job.method, env, job.shots, job.checkpoints, job.bandwidth, job.forgetting)
    t0 = time.perf_counter()
    obs, info = env.reset(seed=job.seed)
    params0 = info["params"]
    policy.reset(info)
    n_steps = env.spec.max_episode_steps if env.spec and env.spec.max_episode_steps else 1000
    change_at = n_steps // 2 if job.scenario == "payload" else None
    errors, torques = [], []
    diverged = False
    for t in range(n_steps):
        if t == change_at:
            name = distal_mass_field(base.params)
            apply_params(env, dataclasses.replace(base.params, **{name: PAYLOAD_FACTOR * getattr(base.params, name)}))
        action = policy.act(obs)
        obs, _, terminated, truncated, info = env.step(action)
        policy.observe(info)
        errors.append(info["tracking_error"])
        torques.append(info["applied_torque"])
        if info["diverged"]:
            diverged = True
        if terminated or truncated:
            break
    wall = time.perf_counter() - t0
    m = episode_metrics(np.array(errors), np.array(torques), job.shots, n_steps)
    result: dict[str, Any] = {
        "method": job.method,
        "episode": job.episode,
        "seed": job.seed,
        **m,
        "params": params0.as_dict(),
        "shots": job.shots,
        "scenario": job.scenario,
        "fallbacks": int(policy.fallbacks),
        "adapted": bool(policy.adapted),
        "diverged": diverged,
        "steps": len(errors),
        "wall_time": wall,
        "job": job.key(),
    }
    if change_at is not None:
        e = np.asarray(errors, dtype=np.float64).reshape(len(errors), -1)
        tail = e[change_at:]
        result["rmse_after_change"] = float(np.sqrt(np.mean(tail**2))) if len(tail) else float("nan")
    if job.trace:
        e = np.asarray(errors, dtype=np.float64).reshape(len(errors), -1)
        result["trace"] = np.sqrt(np.mean(e**2, axis=1)).tolist()
    return result
