"""The one source of the control defaults shared by the library, the CLI, the harness and the suite.

Every function or config that takes one of these takes its default from :data:`DEFAULTS`, and the
CLI's ``--help`` prints them from here; ``tests/test_defaults.py`` checks that they agree.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ControlDefaults:
    """Defaults of online adaptation and of the tracking controllers."""

    shots_per_rank: float = 1.0
    """adaptation shots K = max(1, round(shots_per_rank x r)), r the env's true rank: K = r, the
    paper's "about r samples" """
    bandwidth: float = 5.0
    """closed-loop bandwidth of the tracking error dynamics (rad/s) in ideal sensing"""
    realistic_bandwidth: float = 30.0
    """the same in realistic sensing (rad/s): the feedback designed for the sensor model. On
    validation episodes (train split, seeds 300000 + i) every method's error fell monotonically
    from 5 to 60 rad/s (the actuator noise is rejected by feedback, and the filtered velocity
    noise does little harm), so the bandwidth is capped at a twentieth of the sampling rate
    (2 pi / (20 dt) = 31 rad/s at dt = 10 ms), the digital-control rule of thumb: the simulator
    has none of the structural modes and current-loop dynamics that limit gains on a robot"""
    forgetting: float = 0.995
    """RLS forgetting factor lambda in (0, 1]"""
    gravity: float = 9.81
    """gravitational acceleration of the envs and their closed-form systems (m/s^2)"""
    readapt_every: int = 100
    """gradient learners (MAML, ANIL, CoDA) adapt again every this many transitions"""
    window: int = 50
    """... on the latest max(window, K) transitions"""
    seed: int = 0
    """seed of training data, learners and RL policies"""
    realistic_noise_var: float = 1.0
    """the least-squares models' (the true regressor's, TLDR's) torque-noise variance in realistic
    sensing (N^2 m^2): the order of the label errors the default sensor model makes (5% gain errors
    and 0.5% actuator noise on torques of a few N m); ideal sensing keeps each model's own. With
    exact measurements it holds adaptation near the prior (3e-3 rad against the oracle's 2e-5)"""
    estimate_gains: bool = True
    """in realistic sensing, the least-squares models (the true regressor, TLDR) estimate each
    actuator's gain beside their weights and command ``tau / g`` (issue 21)"""
    estimate_noise: bool = False
    """in realistic sensing, estimate the least-squares models' noise variance from each
    episode's first K rows instead (the evidence maximiser, floored at each model's ideal-sensing
    variance). Not the default: measured at issue 21's first step it is 100x better with exact
    measurements but up to 2x worse under the full default sensor model (docs/control.md)"""
    filter_bandwidth: float | None = 10.0
    """in realistic sensing the least-squares models learn from both sides of ``y = V(x) w`` low-pass
    filtered at this bandwidth (rad/s; :mod:`tldr_gym.controllers.filtering`) instead of from
    differentiated velocities; None: from Savitzky-Golay estimates"""


DEFAULTS = ControlDefaults()


def default_bandwidth(sensing: str) -> float:
    """The error-dynamics bandwidth for a sensing mode: ``DEFAULTS.bandwidth`` in ideal sensing,
    ``DEFAULTS.realistic_bandwidth`` in realistic sensing."""
    return DEFAULTS.realistic_bandwidth if sensing == "realistic" else DEFAULTS.bandwidth


def default_shots(rank: int, shots_per_rank: float = DEFAULTS.shots_per_rank) -> int:
    """K = max(1, round(shots_per_rank x rank))."""
    return max(1, round(shots_per_rank * int(rank)))
