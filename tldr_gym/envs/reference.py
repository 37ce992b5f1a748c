"""Smooth seeded reference trajectories, in registered families.

A family (:class:`ReferenceFamily`) draws one reference per episode from the env's seeded
generator: ``sample(rng, n_joints)`` returns a callable ``t -> (..., 3, n_joints)`` (angle,
velocity and acceleration of every tracked joint at times ``t``). The families:

``sinusoids``
    a sum of sinusoids per joint (:class:`ReferenceSpec`): what every env tracks by default and
    what the meta-training data are collected on;
``fast_sinusoids``
    the same family at 0.5-1 Hz and 1.5x the amplitude (beyond the training family);
``min_jerk``
    smooth point-to-point moves: minimum-jerk steps between random targets (:class:`MinimumJerkSpec`);
``chirp``
    a sinusoid whose frequency sweeps up over the episode (:class:`ChirpSpec`).

A user's own reference is any callable ``t -> (q, q', q'')`` of that shape
(:class:`UserReference`); the env checks every reference it tabulates for shape, finiteness and
its velocity bound (:func:`check_reference_table`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

Reference = Callable[[Any], np.ndarray]
"""``t`` (any shape) -> ``t.shape + (3, n_joints)``: angle, velocity, acceleration (rad, rad/s, rad/s^2)"""


class ReferenceFamily(ABC):
    """How the per-episode reference is drawn."""

    @abstractmethod
    def sample(self, rng: np.random.Generator, n_joints: int) -> Reference:
        """One episode's reference for ``n_joints`` tracked joints, every draw from ``rng``."""


@dataclass(frozen=True)
class ReferenceSpec(ReferenceFamily):
    """How the per-episode reference is drawn: a sum of sinusoids per joint (the ``sinusoids`` family)."""

    offset: float = 0.5
    """the mean angle is drawn from [-offset, offset] (rad)"""
    amplitude: float = 0.8
    """the amplitudes of the components sum to at most this (rad)"""
    min_frequency: float = 0.1
    """lowest component frequency (Hz)"""
    max_frequency: float = 0.5
    """highest component frequency (Hz)"""
    n_components: int = 3
    """sinusoids per joint"""

    def __post_init__(self) -> None:
        if not (self.offset >= 0 and self.amplitude >= 0 and self.n_components >= 1):
            raise ValueError(f"offset and amplitude must be >= 0 and n_components >= 1, got {self}")
        if not (0 < self.min_frequency <= self.max_frequency):
            raise ValueError(f"need 0 < min_frequency <= max_frequency, got {self}")

    def sample(self, rng: np.random.Generator, n_joints: int) -> SinusoidReference:
        k = (n_joints, self.n_components)
        weights = rng.dirichlet(np.ones(self.n_components), size=n_joints)
        return SinusoidReference(
            offset=rng.uniform(-self.offset, self.offset, size=n_joints),
            amplitude=self.amplitude * rng.uniform(0.5, 1.0, size=(n_joints, 1)) * weights,
            omega=2 * np.pi * rng.uniform(self.min_frequency, self.max_frequency, size=k),
            phase=rng.uniform(0, 2 * np.pi, size=k),
        )


@dataclass(frozen=True)
class SinusoidReference:
    """``q_ref(t) = offset + sum_k a_k sin(omega_k t + phase_k)`` per joint, with exact derivatives."""

    offset: np.ndarray
    amplitude: np.ndarray
    omega: np.ndarray
    phase: np.ndarray

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        """Position, velocity and acceleration at times ``t``: shape ``t.shape + (3, n_joints)``."""
        t = np.asarray(t, dtype=np.float64)[..., None, None]
        arg = self.omega * t + self.phase
        s, c = np.sin(arg), np.cos(arg)
        q = self.offset + np.sum(self.amplitude * s, axis=-1)
        qd = np.sum(self.amplitude * self.omega * c, axis=-1)
        qdd = -np.sum(self.amplitude * self.omega**2 * s, axis=-1)
        return np.stack([q, qd, qdd], axis=-2)


def _uniform(rng: np.random.Generator, bound: float, n: int) -> np.ndarray:
    return rng.uniform(-bound, bound, size=n)


@dataclass(frozen=True)
class MinimumJerkSpec(ReferenceFamily):
    """Point-to-point moves: from a random start angle, minimum-jerk steps to random targets."""

    offset: float = 0.5
    """targets are drawn around a mean angle drawn from [-offset, offset] (rad)"""
    amplitude: float = 1.2
    """targets lie within the mean +- amplitude (rad)"""
    min_duration: float = 0.5
    """shortest move (s)"""
    max_duration: float = 1.5
    """longest move (s)"""
    horizon: float = 40.0
    """moves are drawn to cover this long (s); the last target is held after it"""

    def __post_init__(self) -> None:
        if not (self.offset >= 0 and self.amplitude >= 0 and 0 < self.min_duration <= self.max_duration):
            raise ValueError(f"need offset, amplitude >= 0 and 0 < min_duration <= max_duration, got {self}")
        if not self.horizon > 0:
            raise ValueError(f"horizon = {self.horizon!r} is invalid; valid range is (0, inf) s")

    def sample(self, rng: np.random.Generator, n_joints: int) -> MinimumJerkReference:
        n = int(np.ceil(self.horizon / self.min_duration)) + 1
        centre = _uniform(rng, self.offset, n_joints)
        targets = centre + rng.uniform(-self.amplitude, self.amplitude, size=(n + 1, n_joints))
        durations = rng.uniform(self.min_duration, self.max_duration, size=n)
        return MinimumJerkReference(np.concatenate([[0.0], np.cumsum(durations)]), targets)


@dataclass(frozen=True)
class MinimumJerkReference:
    """Minimum-jerk segments: from ``targets[i]`` at ``times[i]`` to ``targets[i+1]`` at ``times[i+1]``,
    at rest at every target, with exact derivatives."""

    times: np.ndarray
    targets: np.ndarray

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        flat = t.reshape(-1)
        i = np.clip(np.searchsorted(self.times, flat, side="right") - 1, 0, len(self.times) - 2)
        t0, duration = self.times[i], self.times[i + 1] - self.times[i]
        s = np.clip((flat - t0) / duration, 0.0, 1.0)[:, None]
        inside = ((flat >= self.times[0]) & (flat <= self.times[-1]))[:, None]
        delta = self.targets[i + 1] - self.targets[i]
        d = duration[:, None]
        q = self.targets[i] + delta * (10 * s**3 - 15 * s**4 + 6 * s**5)
        qd = np.where(inside, delta * (30 * s**2 - 60 * s**3 + 30 * s**4) / d, 0.0)
        qdd = np.where(inside, delta * (60 * s - 180 * s**2 + 120 * s**3) / d**2, 0.0)
        return np.stack([q, qd, qdd], axis=-2).reshape(*t.shape, 3, self.targets.shape[1])


@dataclass(frozen=True)
class ChirpSpec(ReferenceFamily):
    """``q = c + A sin(phi(t))`` with the frequency sweeping linearly from ``f0`` to ``f1`` over ``sweep``
    seconds (and on beyond it), a random phase, centre and amplitude per joint."""

    offset: float = 0.5
    """the centre is drawn from [-offset, offset] (rad)"""
    amplitude: float = 0.8
    """the amplitude is drawn from [amplitude / 2, amplitude] (rad)"""
    f0: float = 0.1
    """start frequency (Hz)"""
    f1: float = 1.0
    """frequency at the end of the sweep (Hz)"""
    sweep: float = 10.0
    """sweep duration (s): an episode of the envs"""

    def __post_init__(self) -> None:
        if not (self.offset >= 0 and self.amplitude >= 0 and 0 < self.f0 and 0 < self.f1 and self.sweep > 0):
            raise ValueError(f"need offset, amplitude >= 0 and f0, f1, sweep > 0, got {self}")

    def sample(self, rng: np.random.Generator, n_joints: int) -> ChirpReference:
        return ChirpReference(
            centre=_uniform(rng, self.offset, n_joints),
            amplitude=self.amplitude * rng.uniform(0.5, 1.0, size=n_joints),
            phase=rng.uniform(0, 2 * np.pi, size=n_joints),
            f0=self.f0,
            rate=(self.f1 - self.f0) / self.sweep,
        )


@dataclass(frozen=True)
class ChirpReference:
    """A linear chirp per joint, with exact derivatives."""

    centre: np.ndarray
    amplitude: np.ndarray
    phase: np.ndarray
    f0: float
    rate: float
    """the frequency's rate of change (Hz/s)"""

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)[..., None]
        phi = 2 * np.pi * (self.f0 * t + 0.5 * self.rate * t**2) + self.phase
        dphi = 2 * np.pi * (self.f0 + self.rate * t)
        ddphi = 2 * np.pi * self.rate
        s, c = np.sin(phi), np.cos(phi)
        q = self.centre + self.amplitude * s
        qd = self.amplitude * c * dphi
        qdd = self.amplitude * (c * ddphi - s * dphi**2)
        return np.stack([q, qd, qdd], axis=-2)


@dataclass(frozen=True)
class UserReference(ReferenceFamily):
    """A user's own reference: ``fn(t) -> (..., 3, n_joints)`` (the same for every episode)."""

    fn: Reference

    def __post_init__(self) -> None:
        if not callable(self.fn):
            raise ValueError(f"reference = {self.fn!r} is invalid; expected a callable t -> (q, q', q'')")

    def sample(self, rng: np.random.Generator, n_joints: int) -> Reference:
        return self.fn


def check_reference_table(table: Any, t: np.ndarray, n_joints: int, max_velocity: float) -> np.ndarray:
    """A reference evaluated at times ``t`` (n,) as a float64 (n, 3, n_joints) table, checked:
    its shape, finite values, and velocities within the env's divergence bound."""
    try:
        a = np.asarray(table, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"the reference returned {type(table).__name__}, not an array of real numbers") from None
    if a.shape != (len(t), 3, n_joints):
        raise ValueError(
            f"the reference must return shape t.shape + (3, {n_joints}) (angle, velocity, "
            f"acceleration per tracked joint), got {a.shape} for {len(t)} times"
        )
    bad = ~np.isfinite(a).all(axis=(1, 2))
    if bad.any():
        raise ValueError(f"the reference is not finite at t = {t[np.argmax(bad)]:g} s")
    fast = np.abs(a[:, 1]).max(axis=1) > max_velocity
    if fast.any():
        raise ValueError(
            f"the reference's velocity {np.abs(a[np.argmax(fast), 1]).max():g} rad/s at "
            f"t = {t[np.argmax(fast)]:g} s exceeds the env's max_velocity = {max_velocity:g} rad/s"
        )
    return a


#: name -> the family, from the env's default (the training family)
REFERENCE_FAMILIES: dict[str, Callable[[ReferenceSpec], ReferenceFamily]] = {
    "sinusoids": lambda default: default,
    "fast_sinusoids": lambda d: replace(d, amplitude=1.5 * d.amplitude, min_frequency=0.5, max_frequency=1.0),
    "min_jerk": lambda d: MinimumJerkSpec(offset=d.offset, amplitude=1.5 * d.amplitude),
    "chirp": lambda d: ChirpSpec(offset=d.offset, amplitude=d.amplitude),
}


def reference_names() -> tuple[str, ...]:
    return tuple(REFERENCE_FAMILIES)


def reference_family(name: str, default: ReferenceSpec) -> ReferenceFamily:
    """The family ``name`` for an env whose default (training) reference is ``default``."""
    if name not in REFERENCE_FAMILIES:
        raise ValueError(f"unknown reference family {name!r}; valid families are {', '.join(REFERENCE_FAMILIES)}")
    return REFERENCE_FAMILIES[name](default)
