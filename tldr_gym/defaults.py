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
    """closed-loop bandwidth of the tracking error dynamics (rad/s)"""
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
    and 0.5% actuator noise on torques of a few N m, estimated accelerations with 0.17 rad/s^2 of
    noise through inertias of order 1 kg m^2); ideal sensing keeps each model's own"""
    filter_bandwidth: float | None = 10.0
    """in realistic sensing the least-squares models learn from both sides of ``y = V(x) w`` low-pass
    filtered at this bandwidth (rad/s; :mod:`tldr_gym.controllers.filtering`) instead of from
    differentiated velocities; None: from Savitzky-Golay estimates"""


DEFAULTS = ControlDefaults()


def default_shots(rank: int, shots_per_rank: float = DEFAULTS.shots_per_rank) -> int:
    """K = max(1, round(shots_per_rank x rank))."""
    return max(1, round(shots_per_rank * int(rank)))
