from __future__ import annotations

from tldr_gym.envs.reference import ReferenceSpec
from tldr_gym.envs.simulation import Link
from tldr_gym.envs.tracking_env import TrackingEnv, parameter_docs
from tldr_gym.physics.pendulum import Pendulum, PendulumParams


@parameter_docs
class PendulumEnv(TrackingEnv[PendulumParams]):
    """
    ## Description
    An actuated pendulum simulated with MuJoCo (hinge about +y, ``q = 0`` hanging down) whose
    physical parameters are drawn anew every episode. The task is to track a smooth reference
    angle (a seeded sum of three sinusoids). The closed-form inverse dynamics are
    ``tau = I q'' + m g l_c sin q + b q'`` with ``I = I_com + m l_c^2``: task-linear in
    ``w* = (I, m g l_c, b)`` (``info["true_weights"]``) with features ``V*(x) = (q'', sin q, q')``
    (:meth:`true_features`).

    ## Action Space
    ``Box(-25, 25, (1,), float32)``: the torque in N m at the one joint, ``pivot``
    (``joint_names``). Larger actions are clipped; ``info["applied_torque"]`` reports what was
    applied. Anything but real finite numbers (NaN, inf, complex, strings, booleans) or a wrong
    shape raises ``ValueError``.

    ## Observation Space
    ``Box((6,), float64)``:

    | index | observation | unit |
    |---|---|---|
    | 0 | cos q | |
    | 1 | sin q | |
    | 2 | q' | rad/s |
    | 3 | reference angle q_ref | rad |
    | 4 | reference velocity | rad/s |
    | 5 | reference acceleration | rad/s^2 |

    The physical parameters are hidden; wrap with :class:`tldr_gym.envs.ObserveParams` to append
    them.

    ## Joints
    ``joint_names = ("pivot",)``: the hinge at the top of the link (MuJoCo's ``joint1``).

    ## Rewards
    ``-(e^2 + 0.1 e'^2) - 1e-3 (tau / 25)^2`` with ``e`` the wrapped angle error after the step.

    ## Starting State
    The reference's start angle plus a uniform offset in [-0.05, 0.05] rad, at the reference's
    start velocity.

    ## Episode End
    Truncation after 1000 steps (10 s; ``max_episode_steps`` of the registration), or at once if
    the state diverges (non-finite, ``|q'| > max_velocity``, or MuJoCo warned of a singular
    inertia or a bad position, velocity or acceleration during the step, which extreme but
    accepted parameters such as ``damping=1e12`` cause): then ``truncated=True`` and
    ``info["diverged"] = True``, and the observation is the last finite state. The ``qacc`` and
    ``model_input`` of that step describe the transition that diverged: drop them from data.

    ## Physical parameters
    Drawn from ``self.np_random`` at each reset from the ``split`` given to the constructor
    (``train`` and ``test`` share the ranges, ``ood`` lies outside them), or given in
    ``reset(options={"params": {...}})`` (fields left out are drawn).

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
    tip would be at the reference angle), ``width``, ``height``. Anything else raises
    ``ValueError`` naming the argument.

    {scenario_doc}

    ## Version History
    * v0: initial release.
    """

    joint_names = ("pivot",)
    tracked_joints = (0,)
    torque_limits = (25.0,)
    default_reference = ReferenceSpec(offset=0.5, amplitude=1.0, min_frequency=0.1, max_frequency=0.5)

    @classmethod
    def make_system(cls, gravity: float) -> Pendulum:
        return Pendulum(damping=True, gravity=gravity)

    @staticmethod
    def links(params: PendulumParams) -> list[Link]:
        return [Link(params.mass, params.length, params.com, params.inertia, params.damping)]
