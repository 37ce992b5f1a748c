"""The episode loops of the package: evaluation, ``tldr-gym rollout``, data collection and
tests run their episodes through :func:`rollout`, or many in lockstep through
:func:`rollout_batch` (a vector env and a batched policy from
:func:`tldr_gym.policies.methods.batched_policy`).

>>> envs = gym.make_vec("tldr_gym/TwoLinkArm-v0", 20, autoreset_mode=AutoresetMode.DISABLED)
>>> episodes = rollout_batch(envs, batched_policy("oracle", envs), seeds=range(20))
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from tldr_gym.policies.policy import Policy

if TYPE_CHECKING:
    from tldr_gym.policies.batched import BatchedPolicy

#: per-step ``info`` entries :func:`rollout` can record
RECORDABLE = ("tracking_error", "applied_torque", "joint_torque", "model_input", "reference", "qacc", "time")


@dataclass(frozen=True)
class Event:
    """Something done to the env before step ``step`` of an episode (a payload, a fault)."""

    step: int
    """the step index (0-based) before which ``apply`` runs"""
    apply: Callable[[Any], None]
    """called with the (wrapped) env"""


@dataclass
class Episode:
    """What one episode recorded: ``steps`` rows per recorded ``info`` entry."""

    seed: int | None
    params: Any
    """the physical parameters at the start of the episode"""
    records: dict[str, np.ndarray]
    """per recorded entry, the stacked per-step values (row t: the ``info`` of step t)"""
    rewards: np.ndarray
    diverged: bool
    """the episode ended because the state diverged (``info["diverged"]``)"""
    steps: int
    frames: list[np.ndarray] = field(default_factory=list)
    states: np.ndarray | None = None
    """joint angles after each step (``env.unwrapped.state[0]``), when asked for"""

    def __getitem__(self, name: str) -> np.ndarray:
        return self.records[name]


def rollout(
    env: Any,
    policy: Policy,
    seed: int | None = None,
    options: dict[str, Any] | None = None,
    max_steps: int | None = None,
    events: Sequence[Event] = (),
    record: Sequence[str] = ("tracking_error", "applied_torque"),
    render_every: int = 0,
    record_states: bool = False,
) -> Episode:
    """Run one episode of ``env`` under ``policy``.

    Parameters
    ----------
    env
        A tldr-gym env (wrapped or not).
    policy
        Any :class:`~tldr_gym.policies.policy.Policy`.
    seed, options
        Passed to ``env.reset``.
    max_steps
        Stop after this many steps (default: the registration's ``max_episode_steps``, else 1000).
    events
        Changes applied to the env before given steps.
    record
        ``info`` entries to keep per step (see :data:`RECORDABLE`).
    render_every
        Keep ``env.render()`` before every n-th step (0: none).
    record_states
        Keep the joint angles after every step.
    """
    bad = [r for r in record if r not in RECORDABLE]
    if bad:
        raise ValueError(f"cannot record {bad}; valid entries are {', '.join(RECORDABLE)}")
    if max_steps is None:
        spec = getattr(env, "spec", None)
        max_steps = spec.max_episode_steps if spec is not None and spec.max_episode_steps else 1000
    if not (isinstance(max_steps, (int, np.integer)) and max_steps >= 1):
        raise ValueError(f"max_steps = {max_steps!r} is invalid; valid range is integers >= 1")
    base = env.unwrapped
    obs, info = env.reset(seed=seed, options=options)
    params = info["params"]
    policy.reset(info)
    by_step = {e.step: e for e in events}
    lists: dict[str, list[Any]] = {name: [] for name in record}
    rewards: list[float] = []
    frames: list[np.ndarray] = []
    states: list[np.ndarray] = []
    diverged = False
    steps = 0
    for t in range(int(max_steps)):
        event = by_step.get(t)
        if event is not None:
            event.apply(env)
        if render_every and t % render_every == 0:
            frames.append(env.render())
        action = policy.act(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        policy.observe(info)
        for name, values in lists.items():
            values.append(info[name])
        rewards.append(float(reward))
        if record_states:
            states.append(base.state[0])
        steps += 1
        if info["diverged"]:
            diverged = True
        if terminated or truncated:
            break
    return Episode(
        seed=seed,
        params=params,
        records={name: np.array(values) for name, values in lists.items()},
        rewards=np.array(rewards),
        diverged=diverged,
        steps=steps,
        frames=frames,
        states=np.array(states) if record_states else None,
    )


@dataclass
class BatchedEpisode(Episode):
    """An :class:`~tldr_gym.evaluation.loop.Episode` of a batch, with the policy's diagnostics
    taken when the episode ended."""

    diagnostics: dict[str, Any] = field(default_factory=dict)


class _SubEnv:
    """Sub-env ``i`` of a vector env as an :class:`~tldr_gym.evaluation.loop.Event` sees an env:
    ``unwrapped``, ``params`` and ``set_params`` (through the vector env, which keeps its batch in step)."""

    def __init__(self, vector_env: Any, i: int):
        self._env, self._i = vector_env, i

    @property
    def unwrapped(self) -> _SubEnv:
        return self

    @property
    def params(self) -> Any:
        return self._env.call("params", indices=[self._i])[0]

    def set_params(self, params: Any) -> Any:
        return self._env.set_params(params, indices=[self._i])[0]


def rollout_batch(
    vector_env: Any,
    policy: BatchedPolicy,
    seeds: Sequence[int],
    max_steps: int | None = None,
    events: Sequence[Event] = (),
    record: Sequence[str] = ("tracking_error", "applied_torque"),
    options: dict[str, Any] | None = None,
) -> list[BatchedEpisode]:
    """Run one episode per sub-env of ``vector_env`` in lockstep under ``policy``.

    Episode ``i`` (seed ``seeds[i]``) records what :func:`~tldr_gym.evaluation.loop.rollout`
    records for it alone: every step up to the one that ended it (diverged or truncated, that step
    included) or ``max_steps`` (default: the vector env's ``max_episode_steps``, else 1000).

    Parameters
    ----------
    vector_env
        A :class:`~tldr_gym.envs.vector.TrackingVectorEnv` (``autoreset_mode`` DISABLED: an ended
        sub-env is reset to keep the batch stepping, and its rows are dropped from then on).
    policy
        A :class:`BatchedPolicy` for ``vector_env.num_envs`` episodes.
    seeds
        One seed per sub-env.
    events
        Applied before their step to every sub-env still running, each seen as an env with
        ``unwrapped``, ``params`` and ``set_params`` (the payload scenario's event works as is).
    record
        ``info`` entries to keep per step (see :data:`~tldr_gym.evaluation.loop.RECORDABLE`).
    options
        Passed to the reset.
    """
    from gymnasium.vector import AutoresetMode

    bad = [r for r in record if r not in RECORDABLE]
    if bad:
        raise ValueError(f"cannot record {bad}; valid entries are {', '.join(RECORDABLE)}")
    base = getattr(vector_env, "unwrapped", vector_env)
    num = int(base.num_envs)
    seeds = [int(s) for s in seeds]
    if len(seeds) != num:
        raise ValueError(f"seeds must hold one seed per sub-env ({num}), got {len(seeds)}")
    if getattr(policy, "n", num) != num:
        raise ValueError(f"the policy is for {policy.n} episodes, the vector env has {num} sub-envs")
    if AutoresetMode(base.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)) is not AutoresetMode.DISABLED:
        raise ValueError("rollout_batch needs a vector env with autoreset_mode=AutoresetMode.DISABLED")
    if max_steps is None:
        max_steps = getattr(base, "max_episode_steps", None) or 1000
    if not (isinstance(max_steps, (int, np.integer)) and max_steps >= 1):
        raise ValueError(f"max_steps = {max_steps!r} is invalid; valid range is integers >= 1")
    obs, info = vector_env.reset(seed=seeds, options=options)
    params = list(info["params"])
    policy.reset(info)
    by_step: dict[int, list[Event]] = {}
    for e in events:
        by_step.setdefault(e.step, []).append(e)
    # the records of every step, allocated at the first step's info (its shapes and dtypes)
    recorded: dict[str, np.ndarray] = {}
    all_rewards = np.zeros((int(max_steps), num))
    diverged = np.zeros(num, dtype=bool)
    steps = np.full(num, int(max_steps), dtype=np.int64)
    running = np.ones(num, dtype=bool)
    all_running = True
    diagnostics: list[dict[str, Any] | None] = [None] * num
    zeros = np.zeros((num, *base.single_action_space.shape))
    for t in range(int(max_steps)):
        for event in by_step.get(t, ()):
            for i in np.flatnonzero(running):
                event.apply(_SubEnv(base, int(i)))
        action = policy.act(obs)
        if not all_running:
            action = np.where(running[:, None], action, zeros)  # ended sub-envs run on, ignored
        obs, reward, terminated, truncated, info = vector_env.step(action)
        policy.observe(info)
        for name in record:
            if name not in recorded:
                first = np.asarray(info[name])
                recorded[name] = np.zeros((int(max_steps), *first.shape), dtype=first.dtype)
            recorded[name][t] = info[name]
        all_rewards[t] = reward
        stopped = np.asarray(terminated) | np.asarray(truncated)
        if not stopped.any():  # nothing diverged either: a diverged step truncates its episode
            continue
        diverged |= running & np.asarray(info["diverged"], dtype=bool)
        ended = running & stopped
        if ended.any():
            now = policy.diagnostics()
            for i in np.flatnonzero(ended):
                diagnostics[i] = now[i]
                steps[i] = t + 1
            running &= ~ended
            all_running = False
            if not running.any():
                break
        # restart what stopped (rows already ended included), so the batch can step on
        obs, _ = vector_env.reset(options={"reset_mask": stopped})
    final = policy.diagnostics()
    return [
        BatchedEpisode(
            seed=seeds[i],
            params=params[i],
            records={name: values[: steps[i], i].copy() for name, values in recorded.items()},
            rewards=all_rewards[: steps[i], i].copy(),
            diverged=bool(diverged[i]),
            steps=int(steps[i]),
            diagnostics=diagnostics[i] or final[i],
        )
        for i in range(num)
    ]
