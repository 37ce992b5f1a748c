"""The two-link chains: the fully actuated arm and the acrobot (elbow actuated only)."""

from __future__ import annotations

from typing import ClassVar

from tldr_gym.envs.reference import ReferenceSpec
from tldr_gym.envs.simulation import Link
from tldr_gym.envs.tracking_env import TrackingEnv, parameter_docs
from tldr_gym.physics.two_link import TwoLink, TwoLinkParams, acrobot, arm

_COMMON_DOC = """
    ## Rewards
    ``-(|e|^2 + 0.1 |e'|^2) - 1e-3 |tau / limit|^2`` with ``e`` the wrapped error of the tracked
    joints after the step.

    ## Episode End
    Truncation after 1000 steps (10 s; ``max_episode_steps`` of the registration), or at once if
    the state diverges (non-finite, any ``|q'| > max_velocity``, or MuJoCo warned of a singular
    inertia or a bad position, velocity or acceleration during the step, which extreme but
    accepted parameters such as ``damping1=1e12`` cause): then ``truncated=True`` and
    ``info["diverged"] = True``, and the observation is the last finite state. The ``qacc`` and
    ``model_input`` of that step describe the transition that diverged: drop them from data.

    ## Physical parameters
    Drawn from ``self.np_random`` at each reset from the ``split`` given to the constructor
    (``train`` and ``test`` share the ranges, ``ood`` lies outside them), or given in
    ``reset(options={"params": {...}})`` (fields left out are drawn). Inertias are about each
    link's centre of mass.

    {param_table}

    ## Simulation
    Euler integration with ``eulerdamp`` disabled at dt = 0.01 s, one MuJoCo step per env step,
    so ``info["qacc"] = (q'_{t+1} - q'_t) / dt`` satisfies the inverse dynamics at
    ``(q_t, q'_t)`` exactly: ``V*(info["model_input"]) w* == info["joint_torque"]``. The position
    update uses the new velocity (semi-implicit Euler), so on a smooth trajectory the velocity
    state lags half a step: a tracking law that compares it with ``q'_ref(t - dt/2)`` tracks
    with the true model to about 1e-5 rad.

    ## Arguments
    ``split`` (``"train" | "test" | "ood"``), ``params`` (a mapping of parameter name -> real
    number: fixed overrides for every episode), ``reference`` (a :class:`ReferenceSpec` or None),
    ``gravity`` (a real number >= 0, m/s^2), ``max_velocity`` (a real number > 0, rad/s, the
    divergence bound), ``start_noise`` (the half-width of the uniform start offsets, rad; 0 starts
    on the reference), ``render_mode`` (``"rgb_array"`` or None; the green marker is where the
    tip would be with the tracked joints at their reference), ``width``, ``height``. Anything
    else raises ``ValueError`` naming the argument.

    {scenario_doc}

    ## Version History
    * v0: initial release.
"""


def _two_link_links(params: TwoLinkParams) -> list[Link]:
    return [
        Link(params.mass1, params.length1, params.com1, params.inertia1, params.damping1),
        Link(params.mass2, params.length2, params.com2, params.inertia2, params.damping2),
    ]


@parameter_docs
class TwoLinkArmEnv(TrackingEnv[TwoLinkParams]):
    __doc__ = (
        """
    ## Description
    A planar two-link arm, both joints actuated, simulated with MuJoCo (hinges about +y,
    ``q = 0`` hanging down, ``q2`` relative to link 1) with physical parameters drawn anew every
    episode. Both joints track a smooth seeded reference. The inverse dynamics are task-linear
    in ``w* = (th1, ..., th5, b1, b2)`` (``info["true_weights"]``, see
    :mod:`tldr_gym.physics.two_link`) with the 2 x 7 regressor :meth:`true_features`.

    ## Action Space
    ``Box([-60, -30], [60, 30], (2,), float32)``: shoulder and elbow torques in N m. Larger
    actions are clipped (``info["applied_torque"]``); anything but real finite numbers (NaN,
    inf, complex, strings, booleans) or a wrong shape raises ``ValueError``.

    ## Observation Space
    ``Box((12,), float64)``: ``cos q1, cos q2, sin q1, sin q2, q1', q2'`` then the reference
    angles, velocities and accelerations of both joints (rad, rad/s, rad/s^2). The physical
    parameters are hidden; :class:`tldr_gym.envs.ObserveParams` appends them.

    ## Joints
    ``joint_names = ("shoulder", "elbow")``: joint 1 (``q1``, MuJoCo's ``joint1``) at the base,
    joint 2 (``q2``, ``joint2``) between the links; both actuated and tracked.

    ## Starting State
    The reference's start angles plus uniform offsets in [-0.05, 0.05] rad, at the reference's
    start velocities.
    """
        + _COMMON_DOC
    )

    joint_names = ("shoulder", "elbow")
    tracked_joints = (0, 1)
    torque_limits = (60.0, 30.0)
    default_reference = ReferenceSpec(offset=0.5, amplitude=0.8, min_frequency=0.1, max_frequency=0.5)

    @classmethod
    def make_system(cls, gravity: float) -> TwoLink:
        return arm(damping=True, gravity=gravity)

    links = staticmethod(_two_link_links)


@parameter_docs
class AcrobotEnv(TrackingEnv[TwoLinkParams]):
    __doc__ = (
        """
    ## Description
    The acrobot: a planar two-link chain with only the elbow actuated, continuous torque,
    simulated with MuJoCo (hinges about +y, ``q = 0`` hanging down, ``q2`` relative to link 1),
    with physical parameters drawn anew every episode. The elbow tracks a smooth seeded
    reference; the shoulder swings freely. ``info["true_weights"]`` and :meth:`true_features`
    are the two-row model ``(0, tau2) = V*(x) w*`` (row 1 is the passive constraint); the
    paper's scalar ``tau2`` target is :func:`tldr_gym.physics.acrobot` with ``rows="elbow"``.
    The collocated partial feedback linearisation (Spong 1995) tracks the elbow exactly with
    the true model.

    ## Action Space
    ``Box(-30, 30, (1,), float32)``: the elbow torque in N m. Larger actions are clipped
    (``info["applied_torque"]``); anything but real finite numbers (NaN, inf, complex, strings,
    booleans) or a wrong shape raises ``ValueError``.

    ## Observation Space
    ``Box((9,), float64)``: ``cos q1, cos q2, sin q1, sin q2, q1', q2'`` then the elbow's reference
    angle, velocity and acceleration (rad, rad/s, rad/s^2). The physical parameters are hidden;
    :class:`tldr_gym.envs.ObserveParams` appends them.

    ## Joints
    ``joint_names = ("shoulder", "elbow")``: joint 1 (``q1``, MuJoCo's ``joint1``) at the base,
    passive; joint 2 (``q2``, ``joint2``) between the links, actuated and tracked.

    ## Starting State
    The shoulder at a uniform angle in [-0.05, 0.05] rad at rest; the elbow at the reference's
    start angle plus a uniform offset in [-0.05, 0.05] rad, at the reference's start velocity.
    """
        + _COMMON_DOC
    )

    joint_names = ("shoulder", "elbow")
    tracked_joints: ClassVar[tuple[int, ...]] = (1,)
    torque_limits = (30.0,)
    default_reference = ReferenceSpec(offset=0.3, amplitude=0.8, min_frequency=0.1, max_frequency=0.5)

    @classmethod
    def make_system(cls, gravity: float) -> TwoLink:
        return acrobot(damping=True, gravity=gravity, rows="both")

    links = staticmethod(_two_link_links)
