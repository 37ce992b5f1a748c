"""The smooth Coulomb friction law the envs apply and the models that know of friction assume:
``tau_f = -c tanh(q' / v_s)`` per joint, and the explicit-Euler stability bound of its coefficient.

The ``friction`` scenario of the envs (:mod:`tldr_gym.envs.scenarios`) draws ``c`` per joint per
episode; a controller's friction columns (:func:`tldr_gym.controllers.adaptation.with_friction`)
use the same ``v_s``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

FRICTION_VELOCITY = 0.25
"""``v_s`` of the smooth Coulomb law (rad/s): friction reaches 76% of ``c`` at ``v_s`` and 99.9%
at ``4 v_s``. Explicit Euler on the law is stable while ``dt c / (v_s M) < 2`` (``M`` the
smallest eigenvalue of the inertia matrix, 0.017 kg m^2 on the out-of-range arms; exactly:
:func:`friction_limit`, which the env checks at every reset): a sharper law would make the step
chatter around zero velocity."""


def friction_torque(qd: Any, coef: Any, v_s: float = FRICTION_VELOCITY) -> np.ndarray:
    """The smooth Coulomb friction torque ``-coef tanh(qd / v_s)`` (N m), element-wise.

    ``qd`` joint velocities (rad/s) and ``coef`` coefficients (N m) broadcast together, e.g.
    ``(..., n_dof)`` and ``(n_dof,)``; ``v_s`` > 0 (rad/s). What the env applies: an oracle adds
    it to the rigid-body torque (``V*(x) w* = joint_torque + friction_torque``)."""
    if not (isinstance(v_s, (int, float, np.integer, np.floating)) and math.isfinite(v_s) and v_s > 0):
        raise ValueError(f"v_s = {v_s!r} is invalid; it must be a real number, valid range is (0, inf) (rad/s)")
    return -np.asarray(coef, dtype=np.float64) * np.tanh(np.asarray(qd, dtype=np.float64) / v_s)


def friction_limit(mass_matrices: np.ndarray, damping: Any, dt: float, v_s: float = FRICTION_VELOCITY) -> float:
    """The largest Coulomb coefficient (N m, the same on every joint) that explicit Euler steps
    stably at every inertia matrix of ``mass_matrices`` (shape ``(..., n, n)``), with the joints'
    viscous ``damping``.

    Near ``q' = 0`` the law ``-c tanh(q' / v_s)`` acts as a viscous damping ``c / v_s``, and the
    explicit Euler velocity update ``v+ = v - dt M^-1 (B + C / v_s) v`` (``B = diag(damping)``,
    ``C = diag(c)``; gravity and Coriolis terms have no slope in ``v`` there) is stable while
    every eigenvalue of ``dt M^-1 (B + C / v_s)`` is below 2. With ``M`` symmetric positive
    definite that is ``(2 / dt) M - B - C / v_s`` positive definite, so every ``c_j`` below
    ``v_s lambda_min((2 / dt) M - B)`` is stable, and that bound is tight for equal coefficients.
    Past it the step overshoots zero velocity: the velocity flips sign every step in a bounded
    cycle that no divergence test sees. 0 if the damping alone is past the limit."""
    low = float(np.linalg.eigvalsh((2.0 / dt) * np.asarray(mass_matrices) - np.diag(damping)).min())
    return max(low, 0.0) * v_s


def friction_is_stable(
    mass_matrices: np.ndarray, damping: Any, coef: Any, dt: float, v_s: float = FRICTION_VELOCITY
) -> bool:
    """Whether explicit Euler steps the friction coefficients ``coef`` (N m per joint) stably at
    every inertia matrix of ``mass_matrices`` (the test of :func:`friction_limit`, per joint)."""
    k = np.diag(np.asarray(damping, dtype=np.float64) + np.asarray(coef, dtype=np.float64) / v_s)
    return bool(np.linalg.eigvalsh((2.0 / dt) * np.asarray(mass_matrices) - k).min() > 0)
