"""Smooth seeded reference trajectories: a sum of sinusoids per tracked joint."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ReferenceSpec:
    """How the per-episode reference is drawn."""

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
