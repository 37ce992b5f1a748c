"""Feedback gains for the computed-torque error dynamics, designed with python-control.

With a perfect inverse-dynamics model the computed-torque law leaves every tracked joint with
the error dynamics of a double integrator,

.. math:: \\ddot e = u, \\qquad u = -K_p e - K_d \\dot e, \\qquad e = q - q_{ref},

so the gains are a state feedback for ``A = [[0, 1], [0, 0]]``, ``B = [[0], [1]]`` per joint.
``control.lqr`` with ``Q = diag(w^4, 2 w^2)``, ``R = 1`` gives ``K_p = w^2``, ``K_d = 2 w``: a
critically damped double pole at ``-w`` (``w`` the bandwidth in rad/s). Pole placement
(``control.acker``) puts the poles at ``w (-zeta +- sqrt(zeta^2 - 1))`` directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GAIN_METHODS = ("lqr", "place")


@dataclass(frozen=True)
class Gains:
    """Per-joint proportional (1/s^2) and derivative (1/s) gains of the error dynamics."""

    kp: np.ndarray
    """proportional gains, shape (k,) (1/s^2)"""
    kd: np.ndarray
    """derivative gains, shape (k,) (1/s)"""

    def __post_init__(self) -> None:
        kp = np.asarray(self.kp, dtype=np.float64).reshape(-1)
        kd = np.asarray(self.kd, dtype=np.float64).reshape(-1)
        if kp.shape != kd.shape:
            raise ValueError(f"kp and kd must have the same shape, got {kp.shape} and {kd.shape}")
        if not (np.all(np.isfinite(kp)) and np.all(np.isfinite(kd)) and np.all(kp > 0) and np.all(kd > 0)):
            raise ValueError(f"gains must be finite and positive, got kp={kp}, kd={kd}")
        object.__setattr__(self, "kp", kp)
        object.__setattr__(self, "kd", kd)

    @property
    def n_joints(self) -> int:
        return int(self.kp.shape[0])

    def closed_loop_poles(self) -> np.ndarray:
        """The poles of ``e'' + K_d e' + K_p e = 0``, shape (k, 2)."""
        return np.array([np.roots([1.0, kd, kp]) for kp, kd in zip(self.kp, self.kd)])


def design_gains(
    n_joints: int,
    bandwidth: float = 10.0,
    method: str = "lqr",
    weights: tuple[float, float, float] | None = None,
    damping_ratio: float = 1.0,
) -> Gains:
    """Design the computed-torque gains for ``n_joints`` decoupled double integrators.

    Parameters
    ----------
    n_joints
        Number of tracked joints k.
    bandwidth
        The closed-loop natural frequency ``w`` (rad/s); used unless ``weights`` are given.
    method
        ``"lqr"`` (``control.lqr`` on the error dynamics) or ``"place"`` (``control.acker``).
    weights
        ``(q_position, q_velocity, r_input)``: explicit LQR weights ``Q = diag(q_p, q_v)``,
        ``R = r`` for every joint (``method="lqr"`` only).
    damping_ratio
        ``zeta`` of the placed poles (``method="place"`` only).
    """
    import control

    if method not in GAIN_METHODS:
        raise ValueError(f"unknown gain method {method!r}; valid methods are {', '.join(GAIN_METHODS)}")
    if not (isinstance(n_joints, (int, np.integer)) and n_joints >= 1):
        raise ValueError(f"n_joints = {n_joints!r} is invalid; valid range is integers >= 1")
    if not (np.isfinite(bandwidth) and bandwidth > 0):
        raise ValueError(f"bandwidth = {bandwidth!r} is invalid; valid range is (0, inf) rad/s")
    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    b = np.array([[0.0], [1.0]])
    if method == "lqr":
        if weights is None:
            qp, qv, r = bandwidth**4, 2.0 * bandwidth**2, 1.0
        else:
            if len(weights) != 3 or not all(np.isfinite(v) and v > 0 for v in weights):
                raise ValueError(f"weights must be three positive numbers (q_p, q_v, r), got {weights!r}")
            qp, qv, r = (float(v) for v in weights)
        k, _, _ = control.lqr(a, b, np.diag([qp, qv]), np.array([[r]]))
    else:
        if weights is not None:
            raise ValueError("weights apply to method='lqr' only")
        if not (np.isfinite(damping_ratio) and damping_ratio > 0):
            raise ValueError(f"damping_ratio = {damping_ratio!r} is invalid; valid range is (0, inf)")
        disc = np.sqrt(complex(damping_ratio**2 - 1.0))
        poles = bandwidth * np.array([-damping_ratio + disc, -damping_ratio - disc])
        k = control.acker(a, b, poles)
    k = np.real(np.asarray(k, dtype=np.complex128)).reshape(2)
    return Gains(np.full(n_joints, k[0]), np.full(n_joints, k[1]))
