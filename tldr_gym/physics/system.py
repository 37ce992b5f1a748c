"""The interface every closed-form system shares: ``y = V*(x) w*(params)``."""

from __future__ import annotations

from typing import ClassVar, Generic, TypeVar

import numpy as np

from tldr_gym.physics.parameters import ParamDistribution, PhysicalParams

P = TypeVar("P", bound=PhysicalParams)


class TaskLinearSystem(Generic[P]):
    """A family of tasks ``y = V*(x) w*``, ``V*(x)`` of shape ``(m, r)``, ``w*`` of shape ``(r,)``.

    Attributes set by subclasses: ``name``, ``params_cls``, ``distribution``, ``input_dim``,
    ``n_outputs`` (m), ``rank`` (r) and ``weight_names``.
    """

    name: str
    params_cls: ClassVar[type[P]]
    distribution: ClassVar[ParamDistribution[P]]
    input_dim: int
    n_outputs: int
    rank: int
    weight_names: tuple[str, ...]

    def weights(self, params: P) -> np.ndarray:
        """The true weights ``w*(params)``, shape ``(r,)``."""
        raise NotImplementedError

    def features(self, x: np.ndarray) -> np.ndarray:
        """The true features ``V*(x)``, shape ``(..., m, r)`` for ``x`` of shape ``(..., input_dim)``."""
        raise NotImplementedError

    def targets(self, params: P, x: np.ndarray) -> np.ndarray:
        """``V*(x) w*``, shape ``(..., m)``."""
        return self.features(x) @ self.weights(params)

    def _check_inputs(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.ndim == 0 or x.shape[-1] != self.input_dim:
            raise ValueError(f"{self.name} inputs must have shape (..., {self.input_dim}), got {x.shape}")
        return x


class DynamicalSystem(TaskLinearSystem[P]):
    """Rigid-body inverse dynamics ``tau = M(q) qdd + h(q, qd)``, task-linear in the weights.

    The input layout follows the paper: ``x = (sin q, cos q, qd, qdd)``, each block of length
    ``n_dof``, so ``input_dim = 4 n_dof``. The targets are the torques of the rows in
    ``output_rows`` (all joints by default).
    """

    n_dof: ClassVar[int]
    actuated: tuple[int, ...]

    @property
    def input_dim(self) -> int:  # type: ignore[override]
        return 4 * self.n_dof

    def inputs(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Stack joint angles, velocities and accelerations (each ``(..., n_dof)``) into ``x``."""
        q, qd, qdd = (np.asarray(a, dtype=np.float64) for a in (q, qd, qdd))
        for label, a in (("q", q), ("qd", qd), ("qdd", qdd)):
            if a.ndim == 0 or a.shape[-1] != self.n_dof:
                raise ValueError(f"{label} must have shape (..., {self.n_dof}), got {a.shape}")
        return np.concatenate([np.sin(q), np.cos(q), qd, qdd], axis=-1)

    def mass_matrix(self, params: P, q: np.ndarray) -> np.ndarray:
        """``M(q)``, shape ``(..., n_dof, n_dof)``."""
        raise NotImplementedError

    def bias(self, params: P, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Coriolis, centrifugal, gravity and damping torques ``h(q, qd)``, shape ``(..., n_dof)``."""
        raise NotImplementedError

    def inverse_dynamics(self, params: P, q, qd, qdd) -> np.ndarray:
        """The joint torques ``M(q) qdd + h(q, qd)`` that realise ``qdd``, shape ``(..., n_dof)``."""
        qdd = np.asarray(qdd, dtype=np.float64)
        return np.einsum("...ij,...j->...i", self.mass_matrix(params, q), qdd) + self.bias(params, q, qd)

    def forward_dynamics(self, params: P, q, qd, tau) -> np.ndarray:
        """The accelerations ``M(q)^-1 (tau - h(q, qd))`` that a torque produces."""
        rhs = np.asarray(tau, dtype=np.float64) - self.bias(params, q, qd)
        return np.linalg.solve(self.mass_matrix(params, q), rhs[..., None])[..., 0]
