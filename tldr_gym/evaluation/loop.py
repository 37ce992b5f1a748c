"""The one episode loop of the package: evaluation, ``tldr-gym rollout``, data collection and
tests all run their episodes through :func:`rollout`."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tldr_gym.evaluation.policy import Policy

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
        Any :class:`~tldr_gym.evaluation.policy.Policy`.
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
