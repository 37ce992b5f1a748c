"""The planar two-link arm and the acrobot in closed form.

Convention (MuJoCo's): hinges about +y, links along -z, ``q = 0`` hanging down, ``q2`` relative
to link 1. With the base parameters

- ``th1 = I1 + m1 lc1^2 + m2 l1^2``
- ``th2 = I2 + m2 lc2^2``
- ``th3 = m2 l1 lc2``
- ``th4 = m1 lc1 + m2 l1``
- ``th5 = m2 lc2``

(``I_i`` about the link's centre of mass) the inverse dynamics are

- ``tau1 = th1 q1'' + th2 (q1'' + q2'') + th3 (c2 (2 q1'' + q2'') - s2 (2 q1' q2' + q2'^2))
  + th4 g s1 + th5 g s12 + b1 q1'``
- ``tau2 = th2 (q1'' + q2'') + th3 (c2 q1'' + s2 q1'^2) + th5 g s12 + b2 q2'``

The fully actuated arm observes both rows (m = 2, r = 7 with damping, 5 without). The acrobot
actuates the elbow only: its scalar target ``tau2`` depends on ``(th2, th3, th5, b2)`` (r = 4, or
the paper's r = 3 without damping), and row 1 is the passive constraint ``0 = Y1(x) w``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tldr_gym.physics.parameters import ParamDistribution, ParamRange, PhysicalParams
from tldr_gym.physics.system import DynamicalSystem

GRAVITY = 9.81
ALL_WEIGHT_NAMES = ("th1", "th2", "th3", "th4", "th5", "b1", "b2")


@dataclass(frozen=True)
class TwoLinkParams(PhysicalParams):
    """Physical parameters of a two-link planar chain (SI units)."""

    mass1: float
    """mass of link 1 (kg)"""
    mass2: float
    """mass of link 2 (kg)"""
    length1: float
    """length of link 1, shoulder to elbow (m)"""
    length2: float
    """length of link 2 (m)"""
    com1: float
    """shoulder to the centre of mass of link 1 (m), in (0, length1]"""
    com2: float
    """elbow to the centre of mass of link 2 (m), in (0, length2]"""
    inertia1: float
    """inertia of link 1 about its centre of mass (kg m^2)"""
    inertia2: float
    """inertia of link 2 about its centre of mass (kg m^2)"""
    damping1: float
    """viscous damping of the shoulder (N m s/rad)"""
    damping2: float
    """viscous damping of the elbow (N m s/rad)"""

    _positive = ("mass1", "mass2", "length1", "length2", "com1", "com2", "inertia1", "inertia2")
    _nonnegative = ("damping1", "damping2")
    _derived = (  # the base parameters th1..th5 (see base_parameters)
        ("th1", (("inertia1",), ("mass1", "com1", "com1"), ("mass2", "length1", "length1"))),
        ("th2", (("inertia2",), ("mass2", "com2", "com2"))),
        ("th3", (("mass2", "length1", "com2"),)),
        ("th4", (("mass1", "com1"), ("mass2", "length1"))),
        ("th5", (("mass2", "com2"),)),
    )

    def _check_consistency(self) -> None:
        for i in (1, 2):
            com, length = getattr(self, f"com{i}"), getattr(self, f"length{i}")
            if com > length:
                raise ValueError(
                    f"parameter 'com{i}' = {com!r} is invalid: the centre of mass must lie on "
                    f"link {i}, valid range is (0, length{i}={length!r}]"
                )


_LINK_RANGES = {
    "mass": ParamRange(0.8, 1.2, 0.5, 1.6, "kg", "mass of link {i}"),
    "length": ParamRange(0.8, 1.2, 0.6, 1.5, "m", "length of link {i}"),
    "com": ParamRange(0.3, 0.5, 0.2, 0.55, "m", "joint {i} to the centre of mass of link {i}"),
    "inertia": ParamRange(0.05, 0.12, 0.02, 0.18, "kg m^2", "inertia of link {i} about its centre of mass"),
    "damping": ParamRange(0.05, 0.2, 0.0, 0.3, "N m s/rad", "viscous damping of joint {i}"),
}

TWO_LINK_DISTRIBUTION = ParamDistribution(
    TwoLinkParams,
    {
        f"{kind}{i}": ParamRange(r.low, r.high, r.ood_low, r.ood_high, r.unit, r.description.format(i=i))
        for kind, r in _LINK_RANGES.items()
        for i in (1, 2)
    },
)


def base_parameters(p: TwoLinkParams) -> np.ndarray:
    """``(th1, ..., th5)`` of the docstring above."""
    return np.array(
        [
            p.inertia1 + p.mass1 * p.com1**2 + p.mass2 * p.length1**2,
            p.inertia2 + p.mass2 * p.com2**2,
            p.mass2 * p.length1 * p.com2,
            p.mass1 * p.com1 + p.mass2 * p.length1,
            p.mass2 * p.com2,
        ]
    )


def regressor(x: np.ndarray, gravity: float = GRAVITY) -> np.ndarray:
    """The full regressor ``Y(x)`` of shape ``(..., 2, 7)``: ``tau = Y(x) (th1..th5, b1, b2)``."""
    s1, s2, c1, c2, qd1, qd2, qdd1, qdd2 = np.moveaxis(np.asarray(x, dtype=np.float64), -1, 0)
    s12 = s1 * c2 + c1 * s2
    zero = np.zeros_like(s1)
    row1 = [
        qdd1,
        qdd1 + qdd2,
        c2 * (2 * qdd1 + qdd2) - s2 * (2 * qd1 * qd2 + qd2**2),
        gravity * s1,
        gravity * s12,
        qd1,
        zero,
    ]
    row2 = [zero, qdd1 + qdd2, c2 * qdd1 + s2 * qd1**2, zero, gravity * s12, zero, qd2]
    return np.stack([np.stack(row1, axis=-1), np.stack(row2, axis=-1)], axis=-2)


class TwoLink(DynamicalSystem[TwoLinkParams]):
    """A two-link chain with the rows in ``output_rows`` as regression targets.

    Parameters
    ----------
    output_rows
        ``(0, 1)`` for both joint torques (the arm; the acrobot's two-row variant whose first
        row is the passive constraint), ``(1,)`` for the elbow torque alone.
    damping
        Whether the viscous damping weights ``b1, b2`` are part of the model.
    actuated
        The actuated joints: ``(0, 1)`` for the arm, ``(1,)`` for the acrobot.
    """

    n_dof = 2
    params_cls = TwoLinkParams
    distribution = TWO_LINK_DISTRIBUTION

    def __init__(
        self,
        name: str = "arm",
        output_rows: tuple[int, ...] = (0, 1),
        actuated: tuple[int, ...] = (0, 1),
        damping: bool = True,
        gravity: float = GRAVITY,
    ):
        if tuple(output_rows) not in ((0, 1), (1,)):
            raise ValueError(f"output_rows must be (0, 1) or (1,), got {output_rows!r}")
        self.name = name  # type: ignore[misc]
        self.output_rows = tuple(output_rows)
        self.actuated = tuple(actuated)
        self.damping = bool(damping)
        self.gravity = float(gravity)
        columns = [0, 1, 2, 3, 4, 5, 6] if self.output_rows == (0, 1) else [1, 2, 4, 6]
        if not self.damping:
            columns = [c for c in columns if c < 5]
        self.columns = tuple(columns)
        self.weight_names = tuple(ALL_WEIGHT_NAMES[c] for c in columns)
        self.n_outputs = len(self.output_rows)
        self.rank = len(columns)

    def weights(self, params: TwoLinkParams) -> np.ndarray:
        full = np.concatenate([base_parameters(params), [params.damping1, params.damping2]])
        return full[list(self.columns)]

    def features(self, x: np.ndarray) -> np.ndarray:
        x = self._check_inputs(x)
        y = regressor(x, self.gravity)
        return y[..., list(self.output_rows), :][..., list(self.columns)]

    def mass_matrix(self, params: TwoLinkParams, q: np.ndarray) -> np.ndarray:
        th1, th2, th3, _, _ = base_parameters(params)
        c2 = np.cos(np.asarray(q, dtype=np.float64)[..., 1])
        m11 = th1 + th2 + 2 * th3 * c2
        m12 = th2 + th3 * c2
        m22 = np.full_like(c2, th2)
        return np.stack([np.stack([m11, m12], -1), np.stack([m12, m22], -1)], -2)

    def bias(self, params: TwoLinkParams, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        _, _, th3, th4, th5 = base_parameters(params)
        q, qd = np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64)
        q1, q2, qd1, qd2 = q[..., 0], q[..., 1], qd[..., 0], qd[..., 1]
        s2, g12 = np.sin(q2), self.gravity * th5 * np.sin(q1 + q2)
        h1 = -th3 * s2 * (2 * qd1 * qd2 + qd2**2) + th4 * self.gravity * np.sin(q1) + g12
        h2 = th3 * s2 * qd1**2 + g12
        if self.damping:
            h1 = h1 + params.damping1 * qd1
            h2 = h2 + params.damping2 * qd2
        return np.stack([h1, h2], axis=-1)


def arm(damping: bool = True, gravity: float = GRAVITY) -> TwoLink:
    """The fully actuated arm: both torques are targets (m = 2)."""
    return TwoLink("arm", (0, 1), (0, 1), damping, gravity)


def acrobot(damping: bool = True, gravity: float = GRAVITY, rows: str = "elbow") -> TwoLink:
    """The acrobot: the elbow torque as the target (``rows="elbow"``, the paper's tau2) or both
    rows, the first being the passive constraint ``0 = Y1(x) w`` (``rows="both"``)."""
    if rows not in ("elbow", "both"):
        raise ValueError(f"rows must be 'elbow' or 'both', got {rows!r}")
    return TwoLink("acrobot", (1,) if rows == "elbow" else (0, 1), (1,), damping, gravity)
