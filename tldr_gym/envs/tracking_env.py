"""The tracking task on a MuJoCo chain with randomised physics: the base of every tldr-gym env."""

from __future__ import annotations

import math
import textwrap
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar, Generic, NamedTuple, TypeVar

import gymnasium as gym
import mujoco
import numpy as np

from tldr_gym.defaults import DEFAULTS
from tldr_gym.envs.reference import (
    Reference,
    ReferenceFamily,
    ReferenceSpec,
    UserReference,
    check_reference_table,
    reference_family,
    reference_names,
)
from tldr_gym.envs.scenarios import (
    DISTURBANCE_STREAM,
    FRICTION_STREAM,
    FRICTION_VELOCITY,
    SENSING_STREAM,
    Disturbance,
    disturbance_level,
    friction_is_stable,
    friction_limit,
    friction_range,
    side_stream,
)
from tldr_gym.envs.sensing import SensorModel, sensor_model
from tldr_gym.envs.simulation import Link, apply_links, chain_xml, mass_matrix
from tldr_gym.envs.step_core import EFFORT_WEIGHT as EFFORT_WEIGHT  # re-exported: importable here as before
from tldr_gym.envs.step_core import VELOCITY_WEIGHT as VELOCITY_WEIGHT
from tldr_gym.envs.step_core import (
    actuate,
    actuated_index,
    check_step,
    episode_constants,
    is_real,
    joint_torques,
    measure,
    measured_observation,
    real_actions,
    speed_bound,
    step_info,
    tracking_reward,
)
from tldr_gym.physics.parameters import PhysicalParams, check_split
from tldr_gym.physics.system import DynamicalSystem

P = TypeVar("P", bound=PhysicalParams)

TIMESTEP = 0.01
#: steps of the reference tabulated at once (the tables :meth:`TrackingEnv.reference_table` gives)
REFERENCE_BLOCK = 1024

#: MuJoCo's warnings that say a step is not the physics: a singular inertia matrix, or a bad
#: position, velocity or acceleration (the ones on which MuJoCo resets the state when its
#: autoreset is on; the chains here turn it off, see :mod:`tldr_gym.envs.simulation`).
INSTABILITY_WARNINGS = (
    mujoco.mjtWarning.mjWARN_INERTIA,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)
# step() sums these counters by literal index (cheaper than four global look-ups)
assert tuple(int(w) for w in INSTABILITY_WARNINGS) == (0, 3, 4, 5), "mjtWarning renumbered"


def _real_number(name: str, value: Any, valid: str, positive: bool = False, at_most: float = math.inf) -> float:
    """``value`` as a float if it is a finite real number >= 0 (> 0 if ``positive``), <= ``at_most``."""
    if is_real(value):
        number = float(value)
        if math.isfinite(number) and (number > 0 if positive else number >= 0) and number <= at_most:
            return number
    raise ValueError(f"{name} = {value!r} is invalid; it must be a real number, valid range is {valid}")


class _Episode(NamedTuple):
    """What a reset draws and checks before it changes anything (:meth:`TrackingEnv._plan_episode`)."""

    params: Any
    reference: Reference
    table: np.ndarray
    """the reference's block 0"""
    qpos: np.ndarray
    friction: np.ndarray | None
    """the Coulomb coefficients (None without friction)"""


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles mapped to [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


class TrackingEnv(gym.Env[np.ndarray, np.ndarray], Generic[P]):
    """Track a smooth reference with a MuJoCo chain whose physics are redrawn every episode.

    Subclasses set the closed-form system, the joints' names (``joint_names``), the joints that
    are tracked, the torque limits, the default reference and how parameters map to links
    (:meth:`links`).

    A step diverges (``truncated=True``, ``info["diverged"] = True``, the last finite state kept)
    when the new state is non-finite or faster than ``max_velocity``, or when MuJoCo raised one of
    :data:`INSTABILITY_WARNINGS` during it (its counters ``data.warning[...].number`` grew).
    """

    # gymnasium declares Env.metadata as an instance variable; it is a class attribute here and there
    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": int(1 / TIMESTEP)}  # type: ignore[misc]

    joint_names: ClassVar[tuple[str, ...]]
    """what a person calls each joint, base first (plots and tables)"""
    tracked_joints: ClassVar[tuple[int, ...]]
    torque_limits: ClassVar[tuple[float, ...]]
    default_reference: ClassVar[ReferenceSpec]
    start_noise: float = 0.05
    """half-width of the uniform start offsets (rad); the ``start_noise`` argument overrides it"""

    def __init__(
        self,
        split: str = "train",
        params: Mapping[str, float] | None = None,
        reference: ReferenceFamily | str | Callable[..., Any] | None = None,
        gravity: float = DEFAULTS.gravity,
        max_velocity: float = 50.0,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        start_noise: float | None = None,
        sensing: str = "ideal",
        encoder_bits: int | None = None,
        angle_noise: float | None = None,
        velocity_noise: float | None = None,
        torque_gain_error: float | None = None,
        torque_noise: float | None = None,
        actuation_delay: int | None = None,
        friction: float | tuple[float, float] | None = None,
        disturbance: float | None = None,
    ):
        self.split = check_split(split)
        self.sensing = sensing
        self.sensor: SensorModel | None = sensor_model(
            sensing,
            encoder_bits=encoder_bits,
            angle_noise=angle_noise,
            velocity_noise=velocity_noise,
            torque_gain_error=torque_gain_error,
            torque_noise=torque_noise,
            actuation_delay=actuation_delay,
        )
        self.friction_range = friction_range(friction)
        self.disturbance_level = disturbance_level(disturbance)
        if start_noise is not None:
            # an instance attribute shadows the class default; 0 starts every episode on the
            # reference (the draws still happen, so parameters and references stay the same)
            # at most pi: a wider offset than half a turn is no start near the reference
            self.start_noise = _real_number("start_noise", start_noise, f"[0, pi = {math.pi!r}] (rad)", at_most=math.pi)
        self.gravity = _real_number("gravity", gravity, "[0, inf) (m/s^2)")
        self.max_velocity = _real_number("max_velocity", max_velocity, "(0, inf) (rad/s)", positive=True)
        if self.sensor is not None and self.sensor.velocity_noise > self.max_velocity:
            raise ValueError(
                f"velocity_noise = {velocity_noise!r} is invalid; valid range is [0, max_velocity = "
                f"{self.max_velocity!r}] (rad/s, a standard deviation)"
            )
        self.system = self.make_system(self.gravity)
        self.fixed_params = self._check_params_mapping("params", params)
        self._true_weights(self.system.params_cls.from_mapping(self.fixed_params, base=self.system.distribution.mean()))
        self.reference_spec = self._reference_family(reference)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode = {render_mode!r} is not supported; valid modes are "
                f"{self.metadata['render_modes']} or None"
            )
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)

        nominal = self.system.distribution.mean()
        view_reach = 1.1 * sum(
            r.high for name, r in self.system.distribution.ranges.items() if name.startswith("length")
        )
        self.model = mujoco.MjModel.from_xml_string(self.xml(nominal, view_reach=view_reach))
        self.data = mujoco.MjData(self.model)
        self.dt = float(self.model.opt.timestep)
        self.n_dof = self.model.nv
        self._site_target = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "target")
        self._renderer: mujoco.Renderer | None = None
        self._bind_views()

        limits = np.asarray(self.torque_limits, dtype=np.float64)
        self._limits = limits
        self._limit_list = limits.tolist()
        self._inv_dt = 1.0 / self.dt
        self._actuated = list(self.system.actuated)
        self._actuated_index = actuated_index(self._actuated)
        # the tracked joints are contiguous: a slice indexes faster than a list
        self._tracked = slice(self.tracked_joints[0], self.tracked_joints[-1] + 1)
        self._tracked_list = list(self.tracked_joints)
        self._speed_bound = speed_bound(self.max_velocity)
        k = len(self.tracked_joints)
        self.action_space = gym.spaces.Box(-limits.astype(np.float32), limits.astype(np.float32), dtype=np.float32)
        n = self.n_dof
        low = np.concatenate([-np.ones(2 * n), np.full(n + 3 * k, -np.inf)])
        self.observation_space = gym.spaces.Box(low, -low, dtype=np.float64)

        self.params: P | None = None
        self.true_weights: np.ndarray | None = None
        self.reference: Reference | None = None
        self._step_count = 0
        self._ref_block = -1
        self._ref_table = np.empty((0, 3, k))
        self._init_scenarios()

    # -- what subclasses define -------------------------------------------------------------
    @classmethod
    def make_system(cls, gravity: float) -> DynamicalSystem[P]:
        raise NotImplementedError

    @staticmethod
    def links(params: P) -> list[Link]:
        raise NotImplementedError

    # -- model ------------------------------------------------------------------------------
    def xml(self, params: P, view_reach: float | None = None) -> str:
        """The MJCF of this env's chain at ``params`` (what a fresh compile would see)."""
        return chain_xml(
            self.links(params),
            self.system.actuated,
            self.torque_limits,
            TIMESTEP,
            self.gravity,
            type(self).__name__,
            view_reach,
        )

    def true_features(self, x: np.ndarray) -> np.ndarray:
        """The closed-form features ``V*(x)``, shape ``(..., n_dof, r)``."""
        return self.system.features(x)

    def set_params(self, params: P | Mapping[str, float]) -> P:
        """Change the physical parameters mid-episode (a payload, wear), keeping the state.

        ``params`` is a parameter dataclass or a mapping of the fields to change; the model is
        updated exactly as at reset, and ``info`` reports the new ``params``/``true_weights``
        from the next step on. Returns the new parameters."""
        if self.params is None:
            raise RuntimeError("call reset() before set_params()")
        if not isinstance(params, self.system.params_cls):
            params = self.system.params_cls.from_mapping(self._check_params_mapping("params", params), base=self.params)
        if self.friction_range is not None:
            self._check_friction(params, self.friction_coef)
        q, qd = self.state
        self._apply_params(params)
        self._qpos[:], self._qvel[:] = q, qd
        mujoco.mj_forward(self.model, self.data)
        return params

    def _check_params_mapping(self, name: str, values: Any) -> dict[str, float]:
        """A copy of ``values`` if it is a mapping (None for none), else a ValueError naming ``name``."""
        if values is None:
            return {}
        if not isinstance(values, Mapping):
            raise ValueError(
                f"{name} = {values!r} is invalid; it must be a mapping of parameter name -> real "
                f"number, valid names are {list(self.system.params_cls.names())}"
            )
        return dict(values)

    def _check_friction(self, params: P, coef: np.ndarray) -> None:
        """A ValueError if explicit Euler steps the Coulomb coefficients ``coef`` unstably with
        ``params`` in some configuration (:func:`~tldr_gym.envs.scenarios.friction_limit`).

        ``M(q)`` of a chain of at most two links depends on ``cos q2`` only, affinely, and the
        smallest eigenvalue of a symmetric matrix is concave in it: the worst configuration is
        ``q2 = 0`` or ``q2 = pi``, so those two decide for every reachable configuration."""
        links = self.links(params)
        configurations = np.zeros((2 if self.n_dof > 1 else 1, self.n_dof))
        if self.n_dof > 1:
            configurations[1, 1] = math.pi
        matrices = mass_matrix(links, configurations)
        damping = np.array([link.damping for link in links])
        if not friction_is_stable(matrices, damping, coef, self.dt, FRICTION_VELOCITY):
            limit = friction_limit(matrices, damping, self.dt, FRICTION_VELOCITY)
            raise ValueError(
                f"friction = {self.friction_range!r} is invalid for parameters {params}: this episode's "
                f"coefficients {np.asarray(coef).tolist()} N m are past explicit Euler's stability limit "
                f"at dt = {self.dt!r} s, valid range is every coefficient < {limit!r} N m for these "
                "parameters (the largest eigenvalue of dt M(q)^-1 (diag(damping) + diag(c) / "
                f"{FRICTION_VELOCITY!r} rad/s) must stay below 2; past it the velocity flips sign every step)"
            )

    def _true_weights(self, params: P) -> np.ndarray:
        """The true weights of ``params``; a ValueError if they overflow at this gravity."""
        weights = self.system.weights(params)
        if not np.all(np.isfinite(weights)):
            bad = [n for n, w in zip(self.system.weight_names, weights) if not np.isfinite(w)]
            raise ValueError(
                f"parameters {params} out of range at gravity = {self.gravity!r}: the true "
                f"weight(s) {bad} overflow; every true weight must be finite"
            )
        return weights

    def _apply_params(self, params: P) -> None:
        weights = self._true_weights(params)
        self.params = params
        self.true_weights = weights
        self.true_weights.flags.writeable = False
        apply_links(self.model, self.data, self.links(params))

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles and velocities (copies)."""
        return self.data.qpos.copy(), self.data.qvel.copy()

    # -- Gymnasium API ----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        episode = self._plan_episode(rng, options)  # every check, before anything changes

        self._apply_params(episode.params)
        mujoco.mj_resetData(self.model, self.data)

        self.reference = episode.reference
        self._step_count = 0
        self._ref_table, self._ref_block = episode.table, 0
        ref = self._ref_table[0]
        qpos = episode.qpos
        qvel = np.zeros(self.n_dof)
        qvel[self._tracked] = ref[1]
        self.data.qpos[:], self.data.qvel[:] = qpos, qvel
        mujoco.mj_forward(self.model, self.data)
        info = self._info(ref, diverged=False)
        if not self.scenario:
            return self._observation(ref, qpos.tolist(), qvel.tolist()), info
        self._draw_scenarios(rng, episode.friction)
        info.update(self._episode_constants())
        if self.sensor is None:
            return self._observation(ref, qpos.tolist(), qvel.tolist()), info
        return self._measured_observation(ref, qpos.tolist(), qvel.tolist(), info), info

    def _plan_episode(self, rng: np.random.Generator, options: Any) -> _Episode:
        """The episode a reset with ``options`` draws from ``rng``, every input checked (a
        ValueError names the first bad one), without changing the env: the reset's own draws in
        its order. The vector env runs it on copies of the sub-envs' generators to refuse a reset
        before it touches any sub-env."""
        if options is None:
            options = {}
        elif not isinstance(options, Mapping):
            raise ValueError(
                f"options = {options!r} is invalid; it must be None or a mapping, valid keys are ['params']"
            )
        unknown = sorted(set(options) - {"params"}, key=repr)
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; valid options are ['params']")
        drawn = self.system.distribution.sample(rng, self.split)
        overrides = {**self.fixed_params, **self._check_params_mapping('options["params"]', options.get("params"))}
        params = self.system.params_cls.from_mapping(overrides, base=drawn)
        self._true_weights(params)
        reference = self.reference_spec.sample(rng, len(self.tracked_joints))
        table = self._tabulate(reference, 0)
        qpos = rng.uniform(-self.start_noise, self.start_noise, size=self.n_dof)
        qpos[self._tracked] += table[0, 0]
        friction = None
        if self.friction_range is not None:
            friction = side_stream(rng, FRICTION_STREAM).uniform(*self.friction_range, size=self.n_dof)
            self._check_friction(params, friction)
        return _Episode(params, reference, table, qpos, friction)

    def step(self, action):
        # The state has one or two joints: Python floats beat NumPy calls (~1 us each) here,
        # which keeps a step within a few times the cost of mj_step itself.
        if self.params is None:
            raise RuntimeError("call reset() before step()")
        a = real_actions(action)  # float64 and float32 (the action space's) go straight to tolist()
        if a.shape != self._limits.shape:
            raise ValueError(f"action must have shape {self._limits.shape}, got shape {a.shape}")
        requested = a.tolist()
        if not all(map(math.isfinite, requested)):
            raise ValueError(f"action must be finite, got {requested}")
        limits = self._limit_list
        tau = [min(max(u, -lim), lim) for u, lim in zip(requested, limits)]
        q0, v0 = self._qpos.tolist(), self._qvel.tolist()
        sin0, cos0 = self._sin, self._cos
        if self.scenario:
            applied, extra = self._actuate(tau, v0)
        else:
            applied, extra = tau, None
        self._ctrl[:] = applied
        w = self._warnings.tolist()
        warned = w[0] + w[3] + w[4] + w[5]  # INSTABILITY_WARNINGS
        mujoco.mj_step(self.model, self.data)
        self._step_count += 1
        w = self._warnings.tolist()
        warned -= w[0] + w[3] + w[4] + w[5]
        q1, v1 = self._qpos.tolist(), self._qvel.tolist()
        qacc = [0.0] * len(v1)
        diverged = check_step(q1, v1, v0, warned != 0, self._speed_bound, self._inv_dt, qacc)
        if diverged:  # keep the last finite state, so no NaN ever reaches an observation
            self._qpos[:], self._qvel[:] = q0, v0
            mujoco.mj_forward(self.model, self.data)
            q1, v1 = q0, v0
        ref = self._reference_at(self._step_count)
        ref_rows = ref.tolist()
        err = [0.0] * len(self._tracked_list)
        effort = [(u / lim) ** 2 for u, lim in zip(tau, limits)]
        reward = tracking_reward(q1, v1, ref_rows[0], ref_rows[1], self._tracked_list, effort, err)
        if extra is None or self.sensor is None:
            obs = self._observation(ref, q1, v1, ref_rows)
        else:
            obs = self._measured_observation(ref, q1, v1, extra)
        assert self.true_weights is not None  # set with the params, at every reset
        applied_torque = np.array(applied)
        info = step_info(
            self.params,
            self.true_weights.copy(),
            ref.copy(),
            self._step_count * self.dt,
            diverged,
            np.array(qacc),
            applied_torque,
            joint_torques(applied_torque, self._actuated_index, self.n_dof),
            np.array(sin0 + cos0 + v0 + qacc),
            np.array(err),
        )
        if extra is not None:
            info.update(extra)
        return obs, reward, False, diverged, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.height, self.width)
        self._place_target()
        self._renderer.update_scene(self.data, camera="side")
        return self._renderer.render()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- helpers ----------------------------------------------------------------------------
    def _place_target(self) -> None:
        """Put the reference marker (site ``target``) at :meth:`_reference_tip` and refresh the
        kinematics, so the scene shows the chain at its current state and the marker there.

        ``mj_step`` leaves ``data``'s positions at the state before its integration, and
        ``update_scene`` draws those: without ``mj_kinematics`` the chain and the marker would
        show an earlier step (or the previous episode, right after a reset). The positions are
        pure functions of ``qpos``, so this changes no later step."""
        model, data, site = self.model, self.data, self._site_target
        tip = self._reference_tip()
        mujoco.mj_kinematics(model, data)
        body = model.site_bodyid[site]
        # the site's position is in its parent body's frame (the world's, for the chains here)
        frame = data.xmat[body].reshape(3, 3)
        model.site_pos[site] = frame.T @ (tip - data.xpos[body])
        mujoco.mj_kinematics(model, data)

    def _reference_family(self, reference: Any) -> ReferenceFamily:
        """The ``reference`` argument as a family: None (the env's default), a family's name, a
        :class:`ReferenceFamily`, or a user's callable ``t -> (q, q', q'')``."""
        if reference is None:
            return self.default_reference
        if isinstance(reference, str):
            return reference_family(reference, self.default_reference)
        if isinstance(reference, ReferenceFamily):
            return reference
        if callable(reference):
            return UserReference(reference)
        raise ValueError(
            f"reference = {reference!r} is invalid; expected None, a family name ({', '.join(reference_names())}), "
            "a ReferenceFamily or a callable t -> (q, q', q'')"
        )

    def reference_table(self, block: int) -> np.ndarray:
        """The episode's reference at steps ``block * REFERENCE_BLOCK`` to ``(block + 1) * REFERENCE_BLOCK - 1``:
        position, velocity and acceleration, shape ``(REFERENCE_BLOCK, 3, len(tracked_joints))``."""
        if self.reference is None:
            raise RuntimeError("call reset() before reference_table()")
        return self._tabulate(self.reference, block)

    def _tabulate(self, reference: Reference, block: int) -> np.ndarray:
        t = (block * REFERENCE_BLOCK + np.arange(REFERENCE_BLOCK)) * self.dt
        return check_reference_table(reference(t), t, len(self.tracked_joints), self.max_velocity)

    def _reference_at(self, step: int) -> np.ndarray:
        block, i = divmod(step, REFERENCE_BLOCK)
        if block != self._ref_block:  # the table of the block the episode is in, kept
            self._ref_table = self.reference_table(block)
            self._ref_block = block
        return self._ref_table[i]

    def _reference_block(self, block: int) -> np.ndarray:
        """:meth:`reference_table`, the kept one when the episode is in ``block`` (a reset tabulates block 0)."""
        self._reference_at(block * REFERENCE_BLOCK)
        return self._ref_table

    def _observation(
        self, ref: np.ndarray, q: list[float], qd: list[float], ref_rows: list[list[float]] | None = None
    ) -> np.ndarray:
        """``(cos q, sin q, q', reference)``; ``ref_rows`` is ``ref.tolist()`` when the caller has it."""
        self._sin, self._cos = [math.sin(a) for a in q], [math.cos(a) for a in q]
        rows = ref.tolist() if ref_rows is None else ref_rows
        return np.array(self._cos + self._sin + qd + rows[0] + rows[1] + rows[2])

    def _info(self, ref: np.ndarray, diverged: bool) -> dict[str, Any]:
        assert self.true_weights is not None  # set with the params, at every reset
        return step_info(self.params, self.true_weights.copy(), ref.copy(), self._step_count * self.dt, diverged)

    # -- sensing, friction and disturbance ---------------------------------------------------
    def _init_scenarios(self) -> None:
        """What the sensing, friction and disturbance arguments fix for every episode."""
        n, limits = self.n_dof, self._limits
        self.scenario = self.sensor is not None or self.friction_range is not None or self.disturbance_level is not None
        """whether any of sensing="realistic", friction or disturbance is on (else the plain env)"""
        # the passive joints of a disturbance take the largest actuator's limit as their scale
        joint_limits = np.full(n, float(limits.max()))
        joint_limits[self._actuated] = limits
        self.disturbance_bounds = (self.disturbance_level or 0.0) * joint_limits
        """the bound of each joint's disturbance torque (N m)"""
        sensor = self.sensor
        self._scenarios_on = (sensor is not None, self.friction_range is not None, self.disturbance_level is not None)
        self._delayed = sensor is not None and sensor.actuation_delay == 1
        self._noise_scale = (
            None
            if sensor is None
            else np.concatenate(
                [np.full(n, sensor.angle_noise), np.full(n, sensor.velocity_noise), sensor.torque_noise * limits]
            )
        )
        self.actuator_gain = np.ones(len(limits))
        """this episode's actuator gains ``1 + e`` (realistic sensing; ones otherwise)"""
        self.friction_coef = np.zeros(n)
        """this episode's Coulomb coefficients per joint (N m; zeros without friction)"""
        self.disturbance: Disturbance | None = None
        """this episode's disturbance (None without)"""
        self._pending = np.zeros(len(limits))  # the command waiting for the next step (actuation_delay=1)
        self._noise_rng: np.random.Generator | None = None
        self._scn_block = -1
        self._scn_table = np.zeros((0, 3 * n + len(limits)))

    def _draw_scenarios(self, rng: np.random.Generator, friction: np.ndarray | None) -> None:
        """This episode's disturbance and sensing draws, from streams seeded by ``rng``, and its
        friction coefficients (drawn by :meth:`_plan_episode` from such a stream)."""
        m = len(self._limit_list)
        if friction is not None:
            self.friction_coef = friction
        if self.disturbance_level is not None:
            self.disturbance = Disturbance.sample(side_stream(rng, DISTURBANCE_STREAM), self.disturbance_bounds)
        if self.sensor is not None:
            self._noise_rng = side_stream(rng, SENSING_STREAM)
            error = self.sensor.torque_gain_error
            self.actuator_gain = 1.0 + self._noise_rng.uniform(-error, error, size=m)
        self._pending = np.zeros(m)
        self._scn_block = -1
        self._scenario_table(0)

    def _scenario_table(self, block: int) -> np.ndarray:
        """The episode's noise and disturbance at steps ``block * REFERENCE_BLOCK`` on, shape
        ``(REFERENCE_BLOCK, 3 n_dof + n_actuators)``: angle noise, velocity noise and torque noise
        (scaled to their levels; zero in ideal sensing), then the disturbance torque (zero without).

        The noise is drawn block after block: blocks must be asked in order (the current one
        again, or the next)."""
        if block != self._scn_block:
            if block != self._scn_block + 1:
                raise RuntimeError(f"scenario block {block} asked after block {self._scn_block}: they go in order")
            n, m = self.n_dof, len(self._limit_list)
            table = np.zeros((REFERENCE_BLOCK, 3 * n + m))
            if self._noise_rng is not None and self._noise_scale is not None:
                table[:, : 2 * n + m] = (
                    self._noise_rng.standard_normal((REFERENCE_BLOCK, 2 * n + m)) * self._noise_scale
                )
            if self.disturbance is not None:
                table[:, 2 * n + m :] = self.disturbance(
                    (block * REFERENCE_BLOCK + np.arange(REFERENCE_BLOCK)) * self.dt
                )
            self._scn_table, self._scn_block = table, block
        return self._scn_table

    def _episode_constants(self) -> dict[str, Any]:
        sensed, friction_on = self.sensor is not None, self.friction_range is not None
        return episode_constants(self.actuator_gain, self.friction_coef, sensed, friction_on)

    def _actuate(self, tau: list[float], v0: list[float]) -> tuple[list[float], dict[str, Any]]:
        """The actuator torques that act in this step (from the commanded, clipped ``tau``), with
        friction and disturbance written to ``qfrc_applied``; and what ``info`` adds."""
        row = self._scenario_table(self._step_count // REFERENCE_BLOCK)[self._step_count % REFERENCE_BLOCK]
        commanded = fed = np.array(tau)
        sensed, friction_on, disturbance_on = self._scenarios_on
        if sensed and self._delayed:
            fed, self._pending = self._pending, commanded
        applied, self._qfrc[:], step_extra = actuate(
            commanded, fed, np.array(v0), row, self.actuator_gain, self.friction_coef, self._limits,
            sensed, friction_on, disturbance_on,
        )  # fmt: skip
        extra = episode_constants(self.actuator_gain, self.friction_coef, sensed, friction_on)
        extra.update(step_extra)
        return (applied.tolist() if sensed else tau), extra

    def _measured_observation(
        self, ref: np.ndarray, q: list[float], qd: list[float], info: dict[str, Any]
    ) -> np.ndarray:
        """The observation of realistic sensing at the current step; the measurements into ``info``."""
        assert self.sensor is not None
        row = self._scenario_table(self._step_count // REFERENCE_BLOCK)[self._step_count % REFERENCE_BLOCK]
        measured_q, measured_qd = measure(np.array(q), np.array(qd), row, self.sensor.angle_resolution)
        self._sin, self._cos = [math.sin(a) for a in q], [math.cos(a) for a in q]  # the truth, for model_input
        info["measured_q"], info["measured_qd"] = measured_q, measured_qd
        return measured_observation(measured_q, measured_qd, ref.ravel())

    def _reference_tip(self) -> np.ndarray:
        """Where the chain's tip would be with the tracked joints at their reference."""
        q = self.data.qpos.copy()
        q[self._tracked] = self._reference_at(self._step_count)[0]
        assert self.params is not None
        lengths = [link.length for link in self.links(self.params)]
        phi = np.cumsum(q)
        return np.array([-np.dot(lengths, np.sin(phi)), 0.0, -np.dot(lengths, np.cos(phi))])

    def _bind_views(self) -> None:
        self._qpos, self._qvel, self._ctrl = self.data.qpos, self.data.qvel, self.data.ctrl
        self._qfrc = self.data.qfrc_applied
        self._warnings = self.data.warning.number  # a view: MuJoCo's counters, read every step

    def __getstate__(self):
        state = self.__dict__.copy()
        for view in ("_renderer", "_qpos", "_qvel", "_ctrl", "_qfrc", "_warnings"):
            state.pop(view, None)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._renderer = None
        self._bind_views()


SCENARIO_DOC = """## Sensing, friction and disturbance
Three more arguments make the env less ideal; each is off by default, and each draws from
generators seeded from ``self.np_random`` at reset after the usual draws, so a seeded episode has
the same parameters, reference and start state with or without them
(:mod:`tldr_gym.envs.sensing`, :mod:`tldr_gym.envs.scenarios`).

``sensing``: ``"ideal"`` (default: the exact state is observed and the clipped action acts) or
``"realistic"``. Realistic levels, each an argument (None: the default, from
:class:`~tldr_gym.envs.sensing.SensorModel`, which says where it comes from):

| argument | default | what |
|---|---|---|
| ``encoder_bits`` | 16 | angles rounded to a count of ``2 pi / 2**bits`` rad (9.6e-5) |
| ``angle_noise`` | 5e-5 rad | std of the white noise added before the rounding |
| ``velocity_noise`` | 0.01 rad/s | std of the velocities' white noise |
| ``torque_gain_error`` | 0.05 | per-episode actuator gain ``1 + U(-0.05, 0.05)`` |
| ``torque_noise`` | 0.005 | std of the torque's white noise, a fraction of the limit |
| ``actuation_delay`` | 0 | 1: the torque of step t is the one commanded at t - 1 (0 first) |

The observation then holds the measured angles (as cos and sin) and velocities. ``info`` keeps
the truth for scoring (``tracking_error``, ``qacc``, ``model_input``, ``joint_torque``,
``applied_torque`` = what acted: ``clip(command x actuator_gain + noise)``, ``actuator_gain``)
and adds the measurements ``measured_q``, ``measured_qd`` (at reset too) and the
``commanded_torque``; :func:`tldr_gym.envs.sensing.measured_info` keeps only what a policy may
see. Rewards (their effort term on the commanded torque) and ``tracking_error`` use the true
state.

``friction``: None (default) or the range of a per-episode, per-joint Coulomb coefficient ``c``:
a real number ``high`` (``U(0, high)``) or a pair ``(low, high)`` in N m (suggested:
:data:`~tldr_gym.envs.scenarios.DEFAULT_FRICTION` = (0.1, 0.5)). The smooth law
``tau_f = -c tanh(q' / 0.25)`` (:func:`~tldr_gym.envs.scenarios.friction_torque`) is applied
through ``qfrc_applied`` from the state before each step; ``info["friction"]`` holds ``c``,
``info["friction_torque"]`` the step's torque. Explicit Euler steps the law stably while
``dt M(q)^-1 (diag(damping) + diag(c) / 0.25)`` has no eigenvalue above 2 (past it the velocity
flips sign every step): a reset or ``set_params`` whose coefficients break that for some
configuration raises ``ValueError`` naming the limit for the episode's parameters
(:func:`~tldr_gym.envs.scenarios.friction_limit`; about 1.7 N m for the lightest pendulum).

Valid sensing levels: ``angle_noise`` in [0, pi] rad, ``velocity_noise`` in [0, max_velocity]
rad/s, ``torque_noise`` in [0, 1], ``torque_gain_error`` in [0, 1), ``encoder_bits`` in [4, 32];
``start_noise`` is in [0, pi] rad.

``disturbance``: None (default) or an amplitude in (0, 1] as a fraction of each joint's torque
limit (passive joints: the largest actuator's; suggested
:data:`~tldr_gym.envs.scenarios.DEFAULT_DISTURBANCE` = 0.02): a sum of three sinusoids per joint
with random amplitudes (summing to at most the bound), frequencies in [0.05, 1] Hz and phases,
through ``qfrc_applied``; ``info["disturbance_torque"]``.

``info["joint_torque"]``, the label the models learn from, stays the actuator torque: with
friction or a disturbance ``V*(info["model_input"]) w*`` no longer equals it but
``joint_torque + friction_torque + disturbance_torque``. Bad values raise ``ValueError``
naming them and the valid range.
"""


def parameter_docs(env_cls: type[TrackingEnv]) -> type[TrackingEnv]:
    """Fill ``{param_table}`` and ``{scenario_doc}`` in the class docstring with the live parameter
    ranges and :data:`SCENARIO_DOC`."""
    dist = env_cls.make_system(9.81).distribution
    table = textwrap.indent(dist.table(), "    ").lstrip()
    scenarios = textwrap.indent(SCENARIO_DOC, "    ").strip()
    env_cls.__doc__ = (env_cls.__doc__ or "").replace("{param_table}", table).replace("{scenario_doc}", scenarios)
    return env_cls


def state_from_observation(obs: np.ndarray, n_dof: int) -> tuple[np.ndarray, np.ndarray]:
    """Recover ``(q, qd)`` (angles in [-pi, pi)) from an observation."""
    obs = np.asarray(obs)
    if obs.shape[-1] < 3 * n_dof:
        raise ValueError(f"observation of shape {obs.shape} holds no {n_dof}-joint state")
    cos, sin, qd = obs[..., :n_dof], obs[..., n_dof : 2 * n_dof], obs[..., 2 * n_dof : 3 * n_dof]
    return np.arctan2(sin, cos), qd.copy()


__all__: Sequence[str] = ["TrackingEnv", "parameter_docs", "state_from_observation", "wrap_angle"]
