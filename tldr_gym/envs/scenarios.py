"""Unmodelled effects of the tldr-gym envs: joint friction and an external torque disturbance.

Both act through MuJoCo's ``data.qfrc_applied``, computed from the state before each step (the
explicit Euler step's own convention), so the torque that acted is known exactly and reported in
``info``:

* ``friction``: smooth Coulomb friction ``tau_f = -c tanh(q' / v_s)`` per joint
  (:func:`friction_torque`, ``v_s`` = :data:`FRICTION_VELOCITY`), the coefficient ``c`` drawn per
  joint per episode. MuJoCo's own ``frictionloss`` is a constraint solved inside the step, whose
  torque the env could not report; the explicit law here has a known torque at every step.
* ``disturbance``: a sum of :data:`DISTURBANCE_COMPONENTS` sinusoids per joint of random
  amplitudes, frequencies in ``[DISTURBANCE_MIN_FREQUENCY, DISTURBANCE_MAX_FREQUENCY]`` Hz and
  phases (:class:`Disturbance`), bounded by a fraction of the joint's torque limit.

Every draw comes from a generator seeded from the env's at reset after the usual draws
(:func:`side_stream`), without drawing from the env's: the parameters, reference and start
state of a seeded episode are the same with and without these effects.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tldr_gym.physics.friction import (
    FRICTION_VELOCITY,
    friction_is_stable,
    friction_limit,
    friction_torque,
)

DEFAULT_FRICTION = (0.1, 0.5)
"""the suggested coefficient range (N m): 0.2-2% of the torque limits. It matters and stays
trackable: the nominal model's steady tracking error (computed torque or PFL at bandwidth 5 rad/s,
test split) grows 1.7-3.5x, to 0.05-0.15 rad, and no episode diverges"""
DEFAULT_DISTURBANCE = 0.02
"""the suggested disturbance amplitude (a fraction of each joint's torque limit: 1.2 N m on the
arm's shoulder): the nominal model's steady error grows 1.6-3x, to 0.05-0.13 rad; at 0.05 the
true model itself errs by 0.08-0.3 rad"""
DISTURBANCE_COMPONENTS = 3
DISTURBANCE_MIN_FREQUENCY = 0.05
"""lowest disturbance frequency (Hz)"""
DISTURBANCE_MAX_FREQUENCY = 1.0
"""highest disturbance frequency (Hz)"""

#: the purposes of :func:`side_stream`: one independent generator each
SENSING_STREAM, FRICTION_STREAM, DISTURBANCE_STREAM = 0, 1, 2


def friction_range(friction: Any) -> tuple[float, float] | None:
    """The ``friction`` argument as a coefficient range ``(low, high)`` in N m (None: no friction).

    A real number ``high`` > 0 means ``(0, high)``; a pair means ``(low, high)`` with
    ``0 <= low <= high``, ``high > 0``."""
    if friction is None:
        return None
    valid = "None, a real number in (0, inf) (the upper bound, N m) or a pair (low, high) with 0 <= low <= high"
    if _real(friction):
        low, high = 0.0, float(friction)
    elif isinstance(friction, Sequence) and not isinstance(friction, str) and len(friction) == 2:
        if not all(map(_real, friction)):
            raise ValueError(f"friction = {friction!r} is invalid; valid values are {valid}")
        low, high = float(friction[0]), float(friction[1])
    else:
        raise ValueError(f"friction = {friction!r} is invalid; valid values are {valid}")
    if not (math.isfinite(high) and 0 <= low <= high and high > 0):
        raise ValueError(f"friction = {friction!r} is invalid; valid values are {valid}")
    return low, high


def disturbance_level(disturbance: Any) -> float | None:
    """The ``disturbance`` argument as an amplitude fraction in (0, 1] (None: no disturbance)."""
    if disturbance is None:
        return None
    if _real(disturbance) and 0 < float(disturbance) <= 1:
        return float(disturbance)
    raise ValueError(
        f"disturbance = {disturbance!r} is invalid; valid values are None or a real number in (0, 1] "
        "(the amplitude as a fraction of each joint's torque limit)"
    )


def _real(value: Any) -> bool:
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, float, np.integer, np.floating))


@dataclass(frozen=True)
class Disturbance:
    """``d_j(t) = sum_k a_jk sin(omega_jk t + phase_jk)``: an external torque per joint (N m)."""

    amplitude: np.ndarray
    """``(n_dof, DISTURBANCE_COMPONENTS)``, N m; each row sums to at most the joint's bound"""
    omega: np.ndarray
    """angular frequencies (rad/s), same shape"""
    phase: np.ndarray
    """phases (rad), same shape"""

    @classmethod
    def sample(cls, rng: np.random.Generator, bounds: np.ndarray) -> Disturbance:
        """One episode's disturbance bounded by ``bounds`` (N m, one per joint), drawn from ``rng``."""
        shape = (len(bounds), DISTURBANCE_COMPONENTS)
        weights = rng.dirichlet(np.ones(DISTURBANCE_COMPONENTS), size=len(bounds))
        frequency = rng.uniform(DISTURBANCE_MIN_FREQUENCY, DISTURBANCE_MAX_FREQUENCY, size=shape)
        return cls(
            amplitude=np.asarray(bounds, dtype=np.float64)[:, None] * weights,
            omega=2 * np.pi * frequency,
            phase=rng.uniform(0, 2 * np.pi, size=shape),
        )

    def __call__(self, t: Any) -> np.ndarray:
        """The torque at times ``t`` (s): shape ``t.shape + (n_dof,)``."""
        t = np.asarray(t, dtype=np.float64)[..., None, None]
        return np.sum(self.amplitude * np.sin(self.omega * t + self.phase), axis=-1)


def side_stream(rng: np.random.Generator, purpose: int) -> np.random.Generator:
    """A generator seeded from ``rng``'s current state and ``purpose``, without drawing from ``rng``.

    The env calls it at reset, after the parameters, reference and start state are drawn: each
    episode (each state of ``rng``) and each purpose gets its own independent stream
    (:class:`numpy.random.SeedSequence` hashes the state), and ``rng`` goes on as if it were not
    there."""
    words: list[int] = []
    _state_words(rng.bit_generator.state, words)
    return np.random.default_rng(np.random.SeedSequence(words, spawn_key=(purpose,)))


def _state_words(state: Any, words: list[int]) -> None:
    """Every integer of a bit generator's state (nested dicts, arrays), in order."""
    if isinstance(state, dict):
        for value in state.values():
            _state_words(value, words)
    elif isinstance(state, np.ndarray):
        words.extend(int(v) for v in state.ravel().astype(np.uint64))
    elif isinstance(state, (int, np.integer)) and not isinstance(state, bool):
        words.append(int(state) % 2**128)


__all__ = [
    "DEFAULT_DISTURBANCE",
    "DEFAULT_FRICTION",
    "DISTURBANCE_COMPONENTS",
    "DISTURBANCE_MAX_FREQUENCY",
    "DISTURBANCE_MIN_FREQUENCY",
    "FRICTION_VELOCITY",
    "Disturbance",
    "disturbance_level",
    "friction_is_stable",
    "friction_limit",
    "friction_range",
    "friction_torque",
    "side_stream",
]
