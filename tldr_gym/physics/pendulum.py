"""The actuated pendulum in closed form (q = 0 hanging down, hinge about +y, link along -z).

.. math:: \\tau = I \\ddot q + m g l_c \\sin q + b \\dot q, \\qquad I = I_{com} + m l_c^2

is linear in the weights :math:`w^* = (I, m g l_c, b)` with features
:math:`V^*(x) = (\\ddot q, \\sin q, \\dot q)`: rank 3, or rank 2 without damping.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tldr_gym.physics.parameters import ParamDistribution, ParamRange, PhysicalParams
from tldr_gym.physics.system import DynamicalSystem

GRAVITY = 9.81


@dataclass(frozen=True)
class PendulumParams(PhysicalParams):
    """Physical parameters of the pendulum (SI units)."""

    mass: float
    """link mass m (kg)"""
    length: float
    """link length l (m); only the geometry and the centre of mass bound depend on it"""
    com: float
    """distance l_c from the pivot to the centre of mass (m), in (0, length]"""
    inertia: float
    """moment of inertia about the centre of mass, about the hinge axis (kg m^2)"""
    damping: float
    """viscous joint damping b (N m s/rad)"""

    _positive = ("mass", "length", "com", "inertia")
    _nonnegative = ("damping",)
    _derived = (
        ("the inertia about the pivot", (("inertia",), ("mass", "com", "com"))),
        ("the static moment", (("mass", "com"),)),
    )

    def _check_consistency(self) -> None:
        if self.com > self.length:
            raise ValueError(
                f"parameter 'com' = {self.com!r} is invalid: the centre of mass must lie on the "
                f"link, valid range is (0, length={self.length!r}]"
            )


PENDULUM_DISTRIBUTION = ParamDistribution(
    PendulumParams,
    {
        "mass": ParamRange(0.8, 1.2, 0.5, 1.6, "kg", "link mass"),
        "length": ParamRange(0.8, 1.2, 0.6, 1.5, "m", "link length"),
        "com": ParamRange(0.3, 0.5, 0.2, 0.55, "m", "pivot to centre of mass"),
        "inertia": ParamRange(0.03, 0.12, 0.015, 0.18, "kg m^2", "inertia about the centre of mass"),
        "damping": ParamRange(0.05, 0.2, 0.0, 0.3, "N m s/rad", "viscous joint damping"),
    },
)


class Pendulum(DynamicalSystem[PendulumParams]):
    """Closed-form pendulum: one joint, one output row."""

    name = "pendulum"
    n_dof = 1
    params_cls = PendulumParams
    distribution = PENDULUM_DISTRIBUTION

    def __init__(self, damping: bool = True, gravity: float = GRAVITY):
        self.damping = bool(damping)
        self.gravity = float(gravity)
        self.weight_names = ("inertia_pivot", "m_g_com", "damping")[: 3 if self.damping else 2]
        self.n_outputs = 1
        self.rank = len(self.weight_names)
        self.actuated = (0,)

    def weights(self, params: PendulumParams) -> np.ndarray:
        w = [params.inertia + params.mass * params.com**2, params.mass * self.gravity * params.com]
        if self.damping:
            w.append(params.damping)
        return np.array(w)

    def features(self, x: np.ndarray) -> np.ndarray:
        x = self._check_inputs(x)
        s, _, qd, qdd = (x[..., i] for i in range(4))
        cols = [qdd, s, qd] if self.damping else [qdd, s]
        return np.stack(cols, axis=-1)[..., None, :]

    def mass_matrix(self, params: PendulumParams, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        inertia = params.inertia + params.mass * params.com**2
        return np.full(q.shape[:-1] + (1, 1), inertia)

    def bias(self, params: PendulumParams, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        q, qd = np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64)
        h = params.mass * self.gravity * params.com * np.sin(q)
        if self.damping:
            h = h + params.damping * qd
        return h
