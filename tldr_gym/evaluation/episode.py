"""One benchmark episode as a plain, picklable job (joblib workers and Dask both run it)."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from tldr_gym.defaults import DEFAULTS

#: what happens in an episode besides tracking: nothing; a payload (the distal mass x
#: PAYLOAD_FACTOR at half time); Coulomb friction on every joint (a per-episode coefficient in
#: the env's default range, :data:`~tldr_gym.envs.scenarios.DEFAULT_FRICTION`); a smooth external
#: torque (:data:`~tldr_gym.envs.scenarios.DEFAULT_DISTURBANCE` of the torque limits)
SCENARIOS = ("none", "payload", "friction", "disturbance")
PAYLOAD_FACTOR = 1.5


def check_scenario(scenario: str) -> str:
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; valid scenarios are {', '.join(SCENARIOS)}")
    return scenario


def check_sensing(sensing: str) -> str:
    from tldr_gym.envs.sensing import SENSING_MODES

    if sensing not in SENSING_MODES:
        raise ValueError(f"unknown sensing mode {sensing!r}; valid modes are {', '.join(SENSING_MODES)}")
    return sensing


def scenario_env_kwargs(scenario: str) -> dict[str, Any]:
    """The env arguments of ``scenario`` (the payload is an event, not an argument)."""
    from tldr_gym.envs.scenarios import DEFAULT_DISTURBANCE, DEFAULT_FRICTION

    if check_scenario(scenario) == "friction":
        return {"friction": DEFAULT_FRICTION}
    if scenario == "disturbance":
        return {"disturbance": DEFAULT_DISTURBANCE}
    return {}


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
    sensing: str = "ideal"
    """"ideal" (policies read the exact state and transitions) or "realistic" (encoder, noise and
    actuator errors; policies get only what is measured)"""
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
        if d["sensing"] == "ideal":
            d.pop("sensing")  # the key of an ideal-sensing episode is the one it had before sensing modes
        return d

    def policy_kwargs(self) -> dict[str, Any]:
        """The arguments of :func:`~tldr_gym.policies.methods.make_policy` (and of
        :func:`~tldr_gym.policies.methods.batched_policy`) this episode's policy is built with,
        besides its method, env, shots and seed. In realistic sensing the least-squares models
        assume the sensors' noise, and the wrapper of :func:`_measured` scores on the ground truth."""
        realistic = self.sensing != "ideal"
        return {
            "bandwidth": self.bandwidth,
            "forgetting": self.forgetting,
            "checkpoint": self.checkpoint,
            "score_model": not realistic,
            "noise_var": None,  # the builders set realistic sensing's (controllers.estimation.realistic_noise_var)
        }

    def env_kwargs(self) -> dict[str, Any]:
        """The arguments of the env (or vector env) this episode runs in."""
        kwargs: dict[str, Any] = {
            "split": self.split,
            "reference": self.reference,
            **scenario_env_kwargs(self.scenario),
        }
        if self.start_on_reference:
            kwargs["start_noise"] = 0.0
        if self.sensing != "ideal":
            kwargs["sensing"] = self.sensing
        return kwargs

    def filename(self) -> str:
        sensing = "" if self.sensing == "ideal" else f"_{self.sensing}"
        return f"{self.method}_k{self.shots}_{self.scenario}{sensing}_ep{self.episode:04d}.json"


def distal_mass_field(params: Any) -> str:
    return "mass2" if "mass2" in params.names() else "mass"


def payload_event(step: int) -> Any:
    """The payload scenario: the distal mass x PAYLOAD_FACTOR before ``step``, the state kept."""
    from tldr_gym.evaluation.loop import Event

    def apply(env: Any) -> None:
        base = env.unwrapped
        name = distal_mass_field(base.params)
        base.set_params(dataclasses.replace(base.params, **{name: PAYLOAD_FACTOR * getattr(base.params, name)}))

    return Event(step, apply)


def _measured(policy: Any, job: EpisodeJob, env: Any, batched: bool = False) -> Any:
    """``policy`` as it runs in realistic sensing: measurements only, transitions estimated
    (:mod:`tldr_gym.policies.measured`), the torque error scored on the ground truth."""
    from tldr_gym.policies.measured import MeasuredBatchedPolicy, MeasuredPolicy, transition_estimator
    from tldr_gym.policies.methods import get_method

    wrapper = MeasuredBatchedPolicy if batched else MeasuredPolicy
    ground_truth = get_method(job.method).needs == "ground_truth"
    return wrapper(policy, transition_estimator(env), ground_truth=ground_truth, score_from=job.shots)


def _frozen(kwargs: dict[str, Any]) -> tuple[tuple[str, Any], ...]:
    return tuple(sorted(kwargs.items()))


@functools.lru_cache(maxsize=8)
def _env(env_id: str, kwargs: tuple[tuple[str, Any], ...]) -> Any:
    import gymnasium as gym

    import tldr_gym  # noqa: F401  (registers the ids)

    return gym.make(env_id, **dict(kwargs))


def run_job(job: EpisodeJob, plugins: Any = None) -> dict[str, Any]:
    """Run one episode; the result row of ``tracking.json`` (plus diagnostics). ``plugins``
    (:class:`~tldr_gym.policies.methods.Plugins`) registers a user's own methods and learners in
    a worker process first."""
    import torch

    from tldr_gym.evaluation.loop import rollout
    from tldr_gym.policies.methods import make_policy

    if plugins is not None:
        plugins.install()
    torch.set_num_threads(1)
    env = _env(job.env_id, _frozen(job.env_kwargs()))
    policy = make_policy(job.method, env, job.shots, seed=job.seed, **job.policy_kwargs())
    if job.sensing != "ideal":
        policy = _measured(policy, job, env)
    n_steps = env.spec.max_episode_steps if env.spec and env.spec.max_episode_steps else 1000
    change_at = n_steps // 2 if job.scenario == "payload" else None
    events = [payload_event(change_at)] if change_at is not None else []
    t0 = time.perf_counter()
    with collect_runtime_warnings() as runtime_warnings:
        ep = rollout(env, policy, seed=job.seed, max_steps=n_steps, events=events)
    wall = time.perf_counter() - t0
    return episode_result(job, ep, policy.diagnostics(), runtime_warnings, wall, n_steps, env.unwrapped.dt, change_at)


@contextlib.contextmanager
def collect_runtime_warnings() -> Iterator[list[str]]:
    """Collect the RuntimeWarnings raised inside (an adaptation that fell back), so they are
    counted per episode rather than printed per step; other warnings pass on."""
    messages: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        yield messages
    messages.extend(str(w.message) for w in caught if issubclass(w.category, RuntimeWarning))
    for w in caught:
        if not issubclass(w.category, RuntimeWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


def episode_result(
    job: EpisodeJob,
    ep: Any,
    diagnostics: dict[str, Any],
    messages: list[str],
    wall: float,
    n_steps: int,
    dt: float,
    change_at: int | None,
) -> dict[str, Any]:
    """The result row of ``tracking.json`` for one finished episode (``run_job`` and ``run_batch`` alike)."""
    from tldr_gym.evaluation.metrics import episode_metrics

    errors = ep["tracking_error"]
    m = episode_metrics(errors, ep["applied_torque"], job.shots, n_steps, dt)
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
        "warnings": len(messages),
        "first_warning": messages[0] if messages else None,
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


@functools.lru_cache(maxsize=8)
def _vector_env(env_id: str, n: int, kwargs: tuple[tuple[str, Any], ...]) -> Any:
    import gymnasium as gym
    from gymnasium.vector import AutoresetMode

    from tldr_gym.envs import env_spec

    return gym.make_vec(
        env_id,
        n,
        vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode.DISABLED,
        max_episode_steps=env_spec(env_id).max_episode_steps,
        **dict(kwargs),
    )


def batch_key(job: EpisodeJob) -> dict[str, Any]:
    """What the jobs of one batch share: the job's key without the episode and its seed."""
    d = job.key()
    d.pop("episode")
    d.pop("seed")
    return d


class _WarningsPerEpisode:
    """A per-episode policy of a batch whose RuntimeWarnings are recorded for its episode alone."""

    def __init__(self, policy: Any):
        self.policy = policy
        self.messages: list[str] = []

    def _call(self, name: str, *args: Any) -> Any:
        with collect_runtime_warnings() as messages:
            out = getattr(self.policy, name)(*args)
        self.messages.extend(messages)
        return out

    def reset(self, info: Any) -> None:
        self._call("reset", info)

    def act(self, obs: Any) -> Any:
        return self._call("act", obs)

    def observe(self, info: Any) -> None:
        self._call("observe", info)

    def diagnostics(self) -> dict[str, Any]:
        return dict(self.policy.diagnostics())


def run_batch(jobs: list[EpisodeJob], plugins: Any = None) -> list[dict[str, Any]]:
    """Run the episodes of ``jobs`` in lockstep in one vector env (:func:`run_job`'s result per job,
    in order, with the same keys and meaning). The jobs must differ only in ``episode``, ``seed``
    and ``trace`` (:func:`batch_key`).

    Two fields differ in how they are measured: ``wall_time`` is the batch's wall time divided by
    its size; ``warnings`` / ``first_warning`` count each episode's own RuntimeWarnings when the
    batch runs one policy per episode (each policy's calls are recorded apart) and each episode's
    own adaptation warnings of a batched gradient learner (MAML, ANIL, CoDA record them per
    episode), but any other warning raised by the vectorised maths or the vector env (which cannot
    tell which episode raised it) is counted for every episode of the batch."""
    import torch

    from tldr_gym.evaluation.loop import rollout_batch
    from tldr_gym.policies.batched import PerEpisodePolicies
    from tldr_gym.policies.batched_learned import BatchedGradientModel
    from tldr_gym.policies.methods import batched_policy

    if not jobs:
        return []
    first = jobs[0]
    shared = batch_key(first)
    for j in jobs[1:]:
        if batch_key(j) != shared:
            raise ValueError(f"the jobs of a batch must differ only in episode, seed and trace; got {j} and {first}")
    if plugins is not None:
        plugins.install()
    torch.set_num_threads(1)
    envs = _vector_env(first.env_id, len(jobs), _frozen(first.env_kwargs()))
    base = envs.unwrapped
    policy: Any = batched_policy(first.method, envs, first.shots, seed=[j.seed for j in jobs], **first.policy_kwargs())
    own: list[_WarningsPerEpisode] = []
    if isinstance(policy, PerEpisodePolicies):
        own = [_WarningsPerEpisode(p) for p in policy.policies]
        policy.policies = own  # type: ignore[assignment]
    gradient = getattr(getattr(policy, "controller", None), "model", None)
    if isinstance(gradient, BatchedGradientModel):
        gradient.raise_warnings = False  # it records each episode's adaptation warnings itself
    if first.sensing != "ideal":
        policy = _measured(policy, first, envs, batched=True)
    n_steps = int(base.max_episode_steps or 1000)
    change_at = n_steps // 2 if first.scenario == "payload" else None
    events = [payload_event(change_at)] if change_at is not None else []
    t0 = time.perf_counter()
    with collect_runtime_warnings() as runtime_warnings:  # counted per batch (see above)
        episodes = rollout_batch(envs, policy, [j.seed for j in jobs], max_steps=n_steps, events=events)
    wall = (time.perf_counter() - t0) / len(jobs)
    dt = base.envs[0].unwrapped.dt

    def messages(i: int) -> list[str]:
        if own:
            return own[i].messages
        return list(gradient.messages[i]) if isinstance(gradient, BatchedGradientModel) else []

    return [
        episode_result(job, ep, ep.diagnostics, messages(i) + runtime_warnings, wall, n_steps, dt, change_at)
        for i, (job, ep) in enumerate(zip(jobs, episodes))
    ]
