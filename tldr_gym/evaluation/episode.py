"""One benchmark episode as a plain, picklable job (joblib workers and Dask both run it)."""

from __future__ import annotations

import dataclasses
import functools
import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from tldr_gym.defaults import DEFAULTS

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
    bandwidth: float = DEFAULTS.bandwidth
    forgetting: float = DEFAULTS.forgetting
    checkpoint: str | None = None
    """the method's checkpoint directory (methods that need one)"""
    start_on_reference: bool = False
    """start the episode exactly on the reference (no initial error): isolates the model from the
    start-up transient"""
    reference: str = "sinusoids"
    """the reference family (:data:`tldr_gym.envs.reference.REFERENCE_FAMILIES`)"""
    checkpoint_sha256: str | None = None
    """checksum of the checkpoint's files: new weights in the same folder are a new job"""
    metrics: int = 2
    """version of the per-episode metrics (2: steady, transient and torque errors): an episode
    file of another version is not reused"""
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


def payload_event(step: int) -> Any:
    """The payload scenario: the distal mass x PAYLOAD_FACTOR before ``step``, the state kept."""
    from tldr_gym.evaluation.rollout import Event

    def apply(env: Any) -> None:
        base = env.unwrapped
        name = distal_mass_field(base.params)
        base.set_params(dataclasses.replace(base.params, **{name: PAYLOAD_FACTOR * getattr(base.params, name)}))

    return Event(step, apply)


@functools.lru_cache(maxsize=8)
def _env(env_id: str, split: str, start_on_reference: bool = False, reference: str = "sinusoids") -> Any:
    import gymnasium as gym

    import tldr_gym  # noqa: F401  (registers the ids)

    kwargs: dict[str, Any] = {"split": split, "reference": reference}
    if start_on_reference:
        kwargs["start_noise"] = 0.0
    return gym.make(env_id, **kwargs)


def run_job(job: EpisodeJob, plugins: Any = None) -> dict[str, Any]:
    """Run one episode; the result row of ``tracking.json`` (plus diagnostics). ``plugins``
    (:class:`~tldr_gym.evaluation.methods.Plugins`) registers a user's own methods and learners in
    a worker process first."""
    import torch

    from tldr_gym.evaluation.methods import episode_metrics, make_policy
    from tldr_gym.evaluation.rollout import rollout

    if plugins is not None:
        plugins.install()
    torch.set_num_threads(1)
    env = _env(job.env_id, job.split, job.start_on_reference, job.reference)
    policy = make_policy(
        job.method,
        env,
        job.shots,
        bandwidth=job.bandwidth,
        forgetting=job.forgetting,
        checkpoint=job.checkpoint,
        seed=job.seed,
        score_model=True,
    )
    n_steps = env.spec.max_episode_steps if env.spec and env.spec.max_episode_steps else 1000
    change_at = n_steps // 2 if job.scenario == "payload" else None
    events = [payload_event(change_at)] if change_at is not None else []
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        # an adaptation that falls back warns: counted per episode here, not printed per step
        warnings.simplefilter("always", RuntimeWarning)
        ep = rollout(env, policy, seed=job.seed, max_steps=n_steps, events=events)
    wall = time.perf_counter() - t0
    runtime_warnings = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    for w in caught:
        if not issubclass(w.category, RuntimeWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    errors = ep["tracking_error"]
    m = episode_metrics(errors, ep["applied_torque"], job.shots, n_steps, env.unwrapped.dt)
    diagnostics = policy.diagnostics()
    result: dict[str, Any] = {
        "method": job.method,
        "episode": job.episode,
        "seed": job.seed,
        **m,
        "params": ep.params.as_dict(),
        "shots": job.shots,
        "scenario": job.scenario,
        "torque_error": diagnostics.get("torque_error"),
        "fallbacks": int(diagnostics["fallbacks"]),
        "warnings": len(runtime_warnings),
        "first_warning": runtime_warnings[0] if runtime_warnings else None,
        "adapted": bool(diagnostics["adapted"]),
        "diverged": ep.diverged,
        "steps": ep.steps,
        "wall_time": wall,
        "job": job.key(),
    }
    e = np.asarray(errors, dtype=np.float64).reshape(len(errors), -1)
    if change_at is not None:
        tail = e[change_at:]
        result["rmse_after_change"] = float(np.sqrt(np.mean(tail**2))) if len(tail) else float("nan")
    if job.trace:
        result["trace"] = np.sqrt(np.mean(e**2, axis=1)).tolist()
    return result
