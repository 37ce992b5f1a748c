"""The electrostatic dipole in an ambient field (the paper's Example 1), static and 2-D.

The potential is task-linear, ``f(x; w) = U x1 + p x1 / |x|^2`` with ``w = (U, p)`` and
``v*(x) = (x1, x1 / |x|^2)`` (signs and constants absorbed into ``w``, the 2-D form of the
authors' code), and the field is ``E = -grad f``. The authors' set-up: nine training tasks
``U in {1, 2, 3} x p in {0.1, 0.2, 0.5}``, four test tasks ``U in {1.5, 4} x p in {0.25, 0.7}``,
a 20 x 20 training grid on ``[-1, 1] x [0.1, 1]`` (away from the singularity at the origin) and a
test grid on ``[-1.1, 1.1] x [0.2, 1.1]``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from tldr_gym.physics.parameters import ParamDistribution, ParamRange, PhysicalParams
from tldr_gym.physics.system import TaskLinearSystem

TRAIN_TASKS = tuple(itertools.product((1.0, 2.0, 3.0), (0.1, 0.2, 0.5)))
TEST_TASKS = tuple(itertools.product((1.5, 4.0), (0.25, 0.7)))
TRAIN_BOX = ((-1.0, 1.0), (0.1, 1.0))
TEST_BOX = ((-1.1, 1.1), (0.2, 1.1))


@dataclass(frozen=True)
class DipoleParams(PhysicalParams):
    """A dipole of moment ``p`` along x1 in an ambient field of strength ``U``."""

    U: float
    """ambient field strength"""
    p: float
    """dipole moment"""


DIPOLE_DISTRIBUTION = ParamDistribution(
    DipoleParams,
    {
        "U": ParamRange(1.0, 3.0, 0.5, 4.0, "", "ambient field strength"),
        "p": ParamRange(0.1, 0.5, 0.05, 0.7, "", "dipole moment"),
    },
)


def grid(box: tuple[tuple[float, float], tuple[float, float]], n: int = 20) -> np.ndarray:
    """An ``n x n`` grid over ``box``, shape ``(n * n, 2)``."""
    (a1, b1), (a2, b2) = box
    g1, g2 = np.meshgrid(np.linspace(a1, b1, n), np.linspace(a2, b2, n), indexing="ij")
    return np.stack([g1.ravel(), g2.ravel()], axis=-1)


class Dipole(TaskLinearSystem[DipoleParams]):
    """Closed-form dipole potential: input ``x = (x1, x2)``, one output, rank 2."""

    name = "dipole"
    params_cls = DipoleParams
    distribution = DIPOLE_DISTRIBUTION
    input_dim = 2
    n_outputs = 1
    rank = 2
    weight_names = ("U", "p")

    def weights(self, params: DipoleParams) -> np.ndarray:
        return np.array([params.U, params.p])

    def features(self, x: np.ndarray) -> np.ndarray:
        x = self._check_inputs(x)
        x1 = x[..., 0]
        r2 = np.sum(x**2, axis=-1)
        return np.stack([x1, x1 / r2], axis=-1)[..., None, :]

    def potential(self, params: DipoleParams, x: np.ndarray) -> np.ndarray:
        return self.targets(params, x)[..., 0]

    def field(self, params: DipoleParams, x: np.ndarray) -> np.ndarray:
        """``E = -grad f``, shape ``(..., 2)``."""
        x = self._check_inputs(x)
        x1, x2 = x[..., 0], x[..., 1]
        r2 = x1**2 + x2**2
        df1 = params.U + params.p * (1.0 / r2 - 2 * x1**2 / r2**2)
        df2 = params.p * (-2 * x1 * x2 / r2**2)
        return -np.stack([df1, df2], axis=-1)

    @staticmethod
    def train_tasks() -> list[DipoleParams]:
        return [DipoleParams(U, p) for U, p in TRAIN_TASKS]

    @staticmethod
    def test_tasks() -> list[DipoleParams]:
        return [DipoleParams(U, p) for U, p in TEST_TASKS]

    @staticmethod
    def train_grid(n: int = 20) -> np.ndarray:
        return grid(TRAIN_BOX, n)

    @staticmethod
    def test_grid(n: int = 20) -> np.ndarray:
        return grid(TEST_BOX, n)
