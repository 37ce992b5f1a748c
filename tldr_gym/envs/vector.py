"""Many episodes of one tldr-gym env in lockstep: :class:`TrackingVectorEnv`.

``gym.make_vec(id, n, vectorization_mode="vector_entry_point")`` builds one (the registry gives each id
its ``vector_entry_point``). The sub-envs are ordinary :class:`~tldr_gym.envs.tracking_env.TrackingEnv`
instances, each with its own MuJoCo model, generator and parameters, which draw every reset exactly as
a single env does. The stepping is batched: MuJoCo's :class:`mujoco.batch.Batch` (mujoco >= 4.0)
steps every sub-env's own model from one ``(n, nstate)`` array of states, bit-identical to
``mj_step`` on each model (its documented guarantee, checked here by the tests), and keeps each
simulation's warning counters, which the divergence test reads. ``mujoco.rollout`` runs many models
too, but on one scratch ``MjData`` per thread, so it cannot tell which model warned. The clipping
and ``info`` are a few NumPy calls on the batch; the divergence tests, errors, rewards, model inputs
and observations one pass of a Numba kernel (:mod:`tldr_gym.envs.vector_kernels`); the references
and scenario tables are the sub-envs' own, tabulated in blocks of
:data:`~tldr_gym.envs.tracking_env.REFERENCE_BLOCK` steps.

Everything a step computes that :meth:`TrackingEnv.step` computes too (the divergence test, the
reward, the realistic actuator and sensors, friction, disturbance, the ``info`` entries) is one
function of :mod:`tldr_gym.envs.step_core` that both call, so the two agree to the last bit. Written
twice are only the squared normalised torques (Python's ``u ** 2`` there, NumPy's
``float_power(u, 2.0)`` here: both C's ``pow``) and the layout of the ideal observation and model
input, which the kernel writes in place; ``tests/test_vector_env.py`` checks the whole on
trajectories of every registered env.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import mujoco
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from mujoco.batch import Batch

from tldr_gym.envs.pendulum import PendulumEnv
from tldr_gym.envs.reference import ReferenceSpec
from tldr_gym.envs.step_core import (
    RESET_KEYS,
    actuate,
    actuated_index,
    episode_constants,
    joint_torques,
    measure,
    measured_observation,
    real_actions,
    speed_bound,
    step_info,
)
from tldr_gym.envs.tracking_env import INSTABILITY_WARNINGS, REFERENCE_BLOCK, TrackingEnv
from tldr_gym.envs.two_link import AcrobotEnv, TwoLinkArmEnv
from tldr_gym.envs.vector_kernels import task_step
from tldr_gym.physics.parameters import PhysicalParams

_STATE = mujoco.mjtState.mjSTATE_INTEGRATION  # what a step depends on: time, qpos, qvel, ctrl, warm start, ...
_VECTOR_ONLY = ("step", "reset", "render", "close")


def _positive_int(name: str, value: Any, valid: str = "[1, inf)") -> int:
    if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)) and value >= 1:
        return int(value)
    raise ValueError(f"{name} = {value!r} is invalid; it must be an integer, valid range is {valid}")


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _masked(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``values`` with the rows outside ``mask`` zeroed (None for objects), as Gymnasium batches info."""
    out = values.copy()
    out[~mask] = None if values.dtype == object else 0
    return out


class TrackingVectorEnv(VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
    """``num_envs`` episodes of one tldr-gym env stepped in lockstep, each with its own physics.

    Batched: observations ``(num_envs, obs_dim)``, actions ``(num_envs, n_actions)``, rewards,
    terminations and truncations ``(num_envs,)``, and ``info`` as Gymnasium's
    :class:`~gymnasium.vector.SyncVectorEnv` batches it: every key of the single env's ``info`` maps to
    an array with the sub-envs along axis 0 (``params``, one dataclass per sub-env, to an object
    array) beside a boolean mask ``info["_key"]`` of the sub-envs that report it.

    Equivalence: ``reset(seed=s)`` seeds sub-env ``i`` with ``s + i`` (or takes a list of seeds);
    each sub-env then gives, bit for bit, the observations, rewards, terminations, truncations and
    ``info`` of ``gym.make(id)`` reset with that seed and stepped with the same actions, including
    the truncation at ``max_episode_steps`` (which ``gym.make_vec`` passes from the registration; a
    direct construction has none, like a bare env), and the whole batch what ``SyncVectorEnv`` over
    such envs returns, autoresets included.

    Autoreset (``metadata["autoreset_mode"]``): ``NEXT_STEP`` (Gymnasium's default; the step after a
    sub-env ends resets it from its own generator, no new seed, ignoring its action: reward 0, not
    terminated or truncated, its reset observation and reset ``info``), ``SAME_STEP`` (the ending step
    resets at once; ``info["final_obs"]`` and ``info["final_info"]`` hold the ending step's) or
    ``DISABLED`` (a sub-env that ended must be reset with ``reset(options={"reset_mask": mask})``
    before the next step). ``reset_mask`` works in every mode.

    A sub-env diverges alone: ``truncations[i]`` and ``info["diverged"][i]`` are True, its
    observation is its last finite state, and the others go on.

    Parameters
    ----------
    num_envs : int
        Sub-envs, >= 1.
    env_cls : type of TrackingEnv, optional
        The env; the subclasses registered for the built-in ids set it.
    split, params, reference, gravity, max_velocity, render_mode, width, height, start_noise
        The env's own arguments, given to every sub-env.
    sensing, encoder_bits, angle_noise, velocity_noise, torque_gain_error, torque_noise, actuation_delay
        The env's sensing arguments.
    friction, disturbance
        The env's unmodelled effects. These and the sensing arguments (see :class:`TrackingEnv`'s subclasses),
        given to every sub-env: each sub-env still equals its single env bit for bit, with the
        scenario's ``info`` entries batched as the others (:func:`tldr_gym.envs.sensing.measured_info`
        cuts a batched info to what a policy may see).
    max_episode_steps : int or None
        Truncate every episode after this many steps (``gym.make_vec`` passes the registration's).
    autoreset_mode : AutoresetMode or str
        ``NEXT_STEP`` (default), ``SAME_STEP`` or ``DISABLED``.
    n_threads : int
        Threads of the MuJoCo batch (including the caller's); the results do not depend on it.

    Notes
    -----
    ``render()`` returns every sub-env's frame, a tuple, as ``SyncVectorEnv`` does (None for each
    without ``render_mode="rgb_array"``). :meth:`set_params`, :meth:`get_attr` and :meth:`call` reach
    the sub-envs; stepping them directly would bypass the batch, so :attr:`envs` is for reading.
    """

    env_cls: ClassVar[type[TrackingEnv] | None] = None

    def __init__(
        self,
        num_envs: int = 1,
        env_cls: type[TrackingEnv] | None = None,
        *,
        split: str = "train",
        params: Mapping[str, float] | None = None,
        reference: ReferenceSpec | None = None,
        gravity: float = 9.81,
        max_velocity: float = 50.0,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        n_threads: int = 1,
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
        cls = env_cls if env_cls is not None else type(self).env_cls
        if not (isinstance(cls, type) and issubclass(cls, TrackingEnv)):
            raise ValueError(f"env_cls = {cls!r} is invalid; it must be a TrackingEnv subclass")
        if type(self).env_cls is not None and cls is not type(self).env_cls:
            raise ValueError(f"env_cls = {cls!r} is invalid; {type(self).__name__} runs {type(self).env_cls!r}")
        self.num_envs = _positive_int("num_envs", num_envs)
        self.max_episode_steps = (
            None
            if max_episode_steps is None
            else _positive_int("max_episode_steps", max_episode_steps, "[1, inf) or None")
        )
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(
                f"autoreset_mode = {autoreset_mode!r} is invalid; valid modes are "
                f"{[m for m in AutoresetMode]} or their values {[m.value for m in AutoresetMode]}"
            ) from None
        self.n_threads = _positive_int("n_threads", n_threads)
        self.envs: tuple[TrackingEnv, ...] = tuple(
            cls(
                split=split,
                params=params,
                reference=reference,
                gravity=gravity,
                max_velocity=max_velocity,
                render_mode=render_mode,
                width=width,
                height=height,
                start_noise=start_noise,
                sensing=sensing,
                encoder_bits=encoder_bits,
                angle_noise=angle_noise,
                velocity_noise=velocity_noise,
                torque_gain_error=torque_gain_error,
                torque_noise=torque_noise,
                actuation_delay=actuation_delay,
                friction=friction,
                disturbance=disturbance,
            )
            for _ in range(self.num_envs)
        )
        first = self.envs[0]
        self.metadata = {**type(first).metadata, "autoreset_mode": self.autoreset_mode}
        self.render_mode = render_mode
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

        n, k = first.n_dof, len(first.tracked_joints)
        self._n, self._k = n, k
        self._dt = first.dt
        self._inv_dt = 1.0 / first.dt
        self._limits = np.asarray(first.torque_limits, dtype=np.float64)
        self._neg_limits = -self._limits
        self._action_shape = (self.num_envs, len(first.torque_limits))
        self._actuated_index = actuated_index(first.system.actuated)
        tracked = list(first.tracked_joints)
        self._tracked = np.array(tracked, dtype=np.int64)
        # the every-row mask of a step's info keys: one read-only array shared by all of them
        self._all = np.ones(self.num_envs, dtype=bool)
        self._all.flags.writeable = False
        self._speed_bound = speed_bound(first.max_velocity)  # the divergence test's
        self._rows = np.arange(self.num_envs)
        self._obs = np.zeros((self.num_envs, 3 * n + 3 * k))  # cos q, sin q, q', reference
        assert self._obs.shape[1:] == self.single_observation_space.shape
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        # the reference tables of the sub-envs, one block each: row i * REFERENCE_BLOCK + s % REFERENCE_BLOCK
        # of _ref_flat (at _ref_pos[i]) is sub-env i's reference at its step s
        self._ref_tables = np.zeros((self.num_envs, REFERENCE_BLOCK, 3, k))
        self._ref_flat = self._ref_tables.reshape(self.num_envs * REFERENCE_BLOCK, 3 * k)
        self._ref_blocks = np.zeros(self.num_envs, dtype=np.int64)
        self._ref_pos = self._rows * REFERENCE_BLOCK
        # lower bounds, as Python ints, on the steps before a table runs out and before the time limit
        self._headroom = 0
        self._limit_in = 0
        self._params = np.full(self.num_envs, None, dtype=object)
        self._weights = np.zeros((self.num_envs, len(first.system.weight_names)))
        self._shared_truth: tuple[np.ndarray, np.ndarray] | None = None
        self._ended = np.zeros(self.num_envs, dtype=bool)  # terminated or truncated at the last step
        self._init_scenarios(first)
        self._any_ended = False
        self._started = False
        self._make_batch(None)

    # -- the MuJoCo batch -------------------------------------------------------------------
    def _make_batch(self, state: np.ndarray | None) -> None:
        self._batch = Batch(self.envs[0].model, self.num_envs, nthread=self.n_threads)
        self._batch.set_models([env.model for env in self.envs])
        if state is not None:
            self._batch.state[:] = state
        self._qpos = self._batch.bind("qpos")
        self._qvel = self._batch.bind("qvel")
        start, n = mujoco.mj_stateSize(self.envs[0].model, mujoco.mjtState.mjSTATE_TIME), self._n
        self._x = self._batch.state[:, start : start + 2 * n]  # qpos and qvel, adjacent in a state row
        for part, view in ((self._x[:, :n], self._qpos), (self._x[:, n:], self._qvel)):
            assert (part.ctypes.data, part.strides) == (view.ctypes.data, view.strides), "state layout changed"
        self._ctrl = self._batch.bind("ctrl")
        self._qfrc = self._batch.bind("qfrc_applied")
        self._warnings = self._batch.warning[:, :, 1]  # a view of each simulation's counters
        self._warn_select = np.zeros(self._warnings.shape[1], dtype=np.int64)
        self._warn_select[[int(w) for w in INSTABILITY_WARNINGS]] = 1

    def _push(self, i: int) -> None:
        """Sub-env ``i``'s state and parameters into the batch (after it reset or changed)."""
        env = self.envs[i]
        mujoco.mj_getState(env.model, env.data, self._batch.state[i], _STATE)
        self._params[i] = env.params
        assert env.true_weights is not None
        self._weights[i] = env.true_weights
        self._shared_truth = None  # stale: rebuilt at the next step
        self._gains[i] = env.actuator_gain
        self._coefs[i] = env.friction_coef

    def _truth(self) -> tuple[np.ndarray, np.ndarray]:
        """Read-only copies of every sub-env's params and true weights, made once per change (a
        step's info shares them, as it shares the ``_key`` masks)."""
        if self._shared_truth is None:
            params, weights = self._params.copy(), self._weights.copy()
            params.flags.writeable = weights.flags.writeable = False
            self._shared_truth = params, weights
        return self._shared_truth

    def _pull(self, i: int) -> TrackingEnv:
        """Sub-env ``i`` brought up to the batch's state (for rendering, reading, set_params)."""
        env = self.envs[i]
        mujoco.mj_setState(env.model, env.data, self._batch.state[i], _STATE)
        mujoco.mj_forward(env.model, env.data)
        env._step_count = int(self._steps[i])
        return env

    def _reset_env(self, i: int, seed: int | None, options: dict[str, Any] | None) -> None:
        env = self.envs[i]
        obs, info = env.reset(seed=seed, options=options)
        self._push(i)
        self._obs[i] = obs
        self._steps[i] = 0
        self._ref_tables[i] = env._reference_block(0)  # tabulated by the reset
        if self._scenario:
            self._scn_tables[i] = env._scenario_table(0)
            self._pending[i] = 0.0
        if self._sensor is not None:
            self._true_sc[i] = env._sin + env._cos
            self._measured_q[i], self._measured_qd[i] = info["measured_q"], info["measured_qd"]
        self._ref_blocks[i] = 0
        self._ref_pos[i] = i * REFERENCE_BLOCK
        self._ended[i] = False

    def _recount(self) -> None:
        """Bring every reference table to its sub-env's step and count the steps to the next event."""
        blocks = self._steps // REFERENCE_BLOCK
        for i in np.flatnonzero(blocks != self._ref_blocks):
            self._ref_tables[i] = self.envs[i].reference_table(int(blocks[i]))
            if self._scenario:
                self._scn_tables[i] = self.envs[i]._scenario_table(int(blocks[i]))
            self._ref_blocks[i] = blocks[i]
        self._ref_pos[:] = self._rows * REFERENCE_BLOCK + self._steps % REFERENCE_BLOCK
        self._headroom = int(np.min((self._ref_blocks + 1) * REFERENCE_BLOCK - 1 - self._steps))
        if self.max_episode_steps is not None:
            self._limit_in = self.max_episode_steps - int(np.max(self._steps))
        self._any_ended = bool(self._ended.any())

    # -- Gymnasium API ----------------------------------------------------------------------
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every sub-env, or those of ``options["reset_mask"]`` (a boolean array ``(num_envs,)``).

        ``seed``: None (each sub-env's generator goes on), an int ``s`` >= 0 (sub-env ``i`` gets
        ``s + i``) or one seed (an int >= 0, or None) per sub-env. The other ``options`` go to every
        reset sub-env. Everything is checked before any sub-env resets: a ValueError (naming the
        value, and the sub-env it refuses) leaves every sub-env as it was."""
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_)):
            if seed < 0:
                raise ValueError(f"seed = {seed!r} is invalid; valid values are None, an integer >= 0 or a sequence")
            seeds = [int(seed) + i for i in range(n)]
        elif isinstance(seed, Sequence) and not isinstance(seed, str) and len(seed) == n:
            seeds = [int(s) if isinstance(s, np.integer) else s for s in seed]
            for index, s in enumerate(seeds):
                if s is not None and not (_is_int(s) and s >= 0):
                    raise ValueError(f"seed[{index}] = {s!r} is invalid; valid values are None or an integer >= 0")
        else:
            raise ValueError(
                f"seed = {seed!r} is invalid; it must be None, an integer or a sequence of {n} integers or None"
            )
        if options is not None and not isinstance(options, Mapping):
            raise ValueError(
                f"options = {options!r} is invalid; it must be None or a mapping, valid keys are "
                "['reset_mask', 'params']"
            )
        options = dict(options) if options is not None else {}
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(n, dtype=bool)
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (n,) and mask.any()):
            raise ValueError(
                f'options["reset_mask"] = {mask!r} is invalid; it must be a boolean NumPy array of shape ({n},) '
                "with at least one True"
            )
        elif not self._started and not mask.all():
            raise ValueError('options["reset_mask"] must select every sub-env at the first reset')
        for j in np.flatnonzero(mask):  # every sub-env's episode drawn on a copy of its generator and checked
            env, sub_seed = self.envs[j], seeds[j]
            rng = copy.deepcopy(env.np_random) if sub_seed is None else seeding.np_random(sub_seed)[0]
            try:
                env._plan_episode(rng, options or None)
            except ValueError as error:
                raise ValueError(f"sub-env {j}: {error}; no sub-env was reset") from error
        try:
            for i in np.flatnonzero(mask):
                self._reset_env(int(i), seeds[i], options or None)
            self._started = True
        finally:  # a sub-env that refused its options leaves the batch as consistent as the others
            self._batch.set_models([env.model for env in self.envs])
            self._recount()
        start = (np.zeros(n), np.zeros(n, dtype=bool))  # time 0, not diverged
        values = step_info(self._params.copy(), self._weights.copy(), self._ref_tables[:, 0], *start)
        info = self._info(values | self._scenario_episode_info(), mask)
        return self._obs.copy(), info

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-env with its row of ``actions`` (shape ``(num_envs, n_actions)``).

        Raises ``ValueError`` on a wrong shape, on anything but real numbers, and on a non-finite
        action of a sub-env that steps (nothing is stepped then); a sub-env that autoresets in this
        call ignores its action, as in ``SyncVectorEnv``."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        mode = self.autoreset_mode
        ended = self._ended
        resetting = self._any_ended and mode is AutoresetMode.NEXT_STEP  # the sub-envs that ended reset now
        if self._any_ended and mode is AutoresetMode.DISABLED:
            raise RuntimeError(
                f"sub-env(s) {np.flatnonzero(ended).tolist()} ended (autoreset_mode DISABLED): reset them with "
                'reset(options={"reset_mask": mask}) before the next step'
            )
        a = self._check_actions(actions, ended if resetting else None)
        n, k, num = self._n, self._k, self.num_envs

        # -- physics: every sub-env's mj_step, from the batch's state rows
        lim = self._limits
        tau = np.minimum(np.maximum(a, self._neg_limits), lim)
        x = self._x  # (qpos, qvel) of every sub-env: a view of the state rows
        x0 = x.copy()
        v0 = x0[:, n:]
        if self._scenario:
            applied, scenario_step = self._actuate(tau, v0, ~ended if resetting else None)
        else:
            applied, scenario_step = tau, {}
        self._ctrl[:] = applied
        warnings, select = self._warnings, self._warn_select
        warned = warnings @ select
        if resetting:
            stepped = ~ended
            if stepped.any():
                self._batch.step(np.flatnonzero(stepped))
            self._steps += stepped
            self._ref_pos += stepped
        else:
            self._batch.step()
            self._steps += 1
            self._ref_pos += 1
        # -- the task: references, then (one kernel pass) the divergence test, errors, rewards,
        # model inputs and observations
        steps = self._steps
        self._headroom -= 1
        if self._headroom < 0:
            self._recount()
        flat_ref = self._ref_flat[self._ref_pos]  # (q_ref, qd_ref, qdd_ref) of the tracked joints
        ref = flat_ref.reshape(num, 3, k)
        old = self._obs
        plain = self._sensor is None
        effort = np.float_power(tau / lim, 2.0)  # Python's u ** 2 (C pow), not u * u
        diverged, qacc = np.empty(num, dtype=bool), np.empty((num, n))
        err, rewards = np.empty((num, k)), np.empty(num)
        model_input, obs = np.empty((num, 4 * n)), np.empty_like(old)
        all_ok = task_step(
            x, x0, warned, warnings, select, self._speed_bound, flat_ref, self._tracked, old, effort,
            self._inv_dt, plain, diverged, qacc, err, rewards, model_input, obs,
        )  # fmt: skip
        if plain:
            scenario_common = self._scenario_episode_info() if self._scenario else {}
        else:  # the observation holds measurements: the regression input is the truth
            model_input = np.concatenate((self._true_sc, v0, qacc), axis=1)
            obs, scenario_common = self._measure(self._qpos, self._qvel, flat_ref)
        self._obs = obs
        joint_torque = joint_torques(applied, self._actuated_index, n)
        terminations = np.zeros(num, dtype=bool)  # the task never terminates
        any_ended = not all_ok
        if self.max_episode_steps is not None:
            self._limit_in -= 1
            if self._limit_in <= 0:
                truncations = diverged | (steps >= self.max_episode_steps)
                any_ended = bool(truncations.any())
            else:
                truncations = diverged.copy()
        else:
            truncations = diverged.copy()
        times = steps * self._dt

        # -- autoreset
        if resetting:
            reset = ended.copy()  # NEXT_STEP: the sub-envs that ended at the previous step
        elif mode is AutoresetMode.SAME_STEP and any_ended:
            reset = truncations.copy()
        else:
            self._ended = truncations.copy()
            self._any_ended = any_ended
            params, weights = self._truth()
            motion = (qacc, applied, joint_torque, model_input, err)
            info = step_info(params, weights, ref, times, diverged, *motion, every=self._all)
            if self._scenario:
                info |= self._info({**scenario_common, **scenario_step}, None)
            return obs.copy(), rewards, terminations, truncations, info

        # some sub-envs reset in this call: their rows of info are their reset's (SyncVectorEnv's batching)
        motion = (qacc, applied, joint_torque, model_input, err)
        step_only = step_info(self._params.copy(), self._weights.copy(), ref, times, diverged, *motion)
        common = {key: step_only.pop(key) for key in RESET_KEYS} | scenario_common
        step_only |= scenario_step
        final: dict[str, Any] = {}
        if mode is AutoresetMode.SAME_STEP:
            final["final_obs"] = np.full(num, None, dtype=object)
            for i in np.flatnonzero(reset):
                final["final_obs"][i] = obs[i].copy()
            final["_final_obs"] = reset.copy()
            final["final_info"] = self._info({**common, **step_only}, reset)
            final["_final_info"] = reset.copy()
        for i in np.flatnonzero(reset):
            self._reset_env(int(i), None, None)
        self._batch.set_models([env.model for env in self.envs])
        common["true_weights"][reset] = self._weights[reset]
        common["reference"][reset] = self._ref_tables[reset, 0]
        common["time"][reset] = 0.0
        common["diverged"][reset] = False
        for key, value in self._scenario_episode_info().items():
            common[key][reset] = value[reset]
        common["params"] = self._params.copy()
        info = self._info(common, None)
        if not reset.all():
            info |= self._info(step_only, ~reset)
        info |= final
        if mode is AutoresetMode.NEXT_STEP:
            rewards[reset] = 0.0
            truncations[reset] = False
        self._ended = truncations & ~reset
        self._recount()
        return obs.copy(), rewards, terminations, truncations, info

    # -- sensing, friction and disturbance ---------------------------------------------------
    def _init_scenarios(self, first: TrackingEnv) -> None:
        """The batch's copies of the sub-envs' scenario state (:meth:`TrackingEnv._actuate`'s)."""
        num, n, m = self.num_envs, self._n, len(self._limits)
        self._scenario, self._sensor = first.scenario, first.sensor
        _, self._friction_on, self._disturbance_on = first._scenarios_on
        # the sub-envs' noise and disturbance tables, as the reference tables (rows at _ref_pos)
        self._scn_tables = np.zeros((num, REFERENCE_BLOCK if self._scenario else 0, 3 * n + m))
        self._scn_flat = self._scn_tables.reshape(-1, 3 * n + m)
        self._gains = np.ones((num, m))
        self._coefs = np.zeros((num, n))
        self._pending = np.zeros((num, m))
        self._true_sc = np.zeros((num, 2 * n))  # sin q, cos q of the true angles (realistic sensing)
        self._measured_q = np.zeros((num, n))  # the measurements of each sub-env's last reset
        self._measured_qd = np.zeros((num, n))

    def _scenario_episode_info(self) -> dict[str, np.ndarray]:
        """The per-episode scenario entries of info (fresh arrays), and the reset measurements."""
        values = episode_constants(self._gains, self._coefs, self._sensor is not None, self._friction_on)
        if self._sensor is not None:
            values["measured_q"] = self._measured_q.copy()
            values["measured_qd"] = self._measured_qd.copy()
        return values

    def _actuate(
        self, tau: np.ndarray, v0: np.ndarray, stepped: np.ndarray | None
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """:meth:`TrackingEnv._actuate` over the batch: the actuator torques that act, friction and
        disturbance into ``qfrc_applied``, and the step's entries of info. ``stepped``: the rows
        that step (None: all)."""
        row = self._scn_flat[self._ref_pos]  # each sub-env's noise and disturbance at its current step
        fed = tau
        if self._sensor is not None and self._sensor.actuation_delay:
            fed = self._pending.copy()
            if stepped is None:
                self._pending[:] = tau
            else:
                self._pending[stepped] = tau[stepped]
        sensed = self._sensor is not None
        args = (self._gains, self._coefs, self._limits, sensed, self._friction_on, self._disturbance_on)
        applied, self._qfrc[:], extra = actuate(tau, fed, v0, row, *args)
        return applied, extra

    def _measure(self, qpos: np.ndarray, qvel: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Realistic sensing: the observation of the measured state and the reference ``ref``, and
        the per-episode and measured entries of info; the true sin and cos kept for the next step's
        regression input."""
        assert self._sensor is not None
        row = self._scn_flat[self._ref_pos]
        measured_q, measured_qd = measure(qpos, qvel, row, self._sensor.angle_resolution)
        obs = measured_observation(measured_q, measured_qd, ref)
        self._true_sc = np.concatenate((np.sin(qpos), np.cos(qpos)), axis=1)
        values = self._scenario_episode_info()
        values["measured_q"], values["measured_qd"] = measured_q, measured_qd
        return obs, values

    def _check_actions(self, actions: Any, skipped: np.ndarray | None) -> np.ndarray:
        """``actions`` as float64 ``(num_envs, n_actions)``; a ValueError unless real, of that shape and
        finite in every row but the ``skipped`` ones (which become 0)."""
        a = real_actions(actions)
        if a.shape != self._action_shape:
            raise ValueError(
                f"actions must have shape (num_envs, n_actions) = {self._action_shape}, got shape {a.shape}"
            )
        if a.dtype != np.float64:
            a = a.astype(np.float64)
        if skipped is not None:
            a = np.where(skipped[:, None], 0.0, a)
        if not np.isfinite(a).all():
            i = int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0])
            raise ValueError(f"actions of sub-env {i} must be finite, got actions[{i}] = {a[i].tolist()}")
        return a

    def _info(self, values: dict[str, np.ndarray], mask: np.ndarray | None) -> dict[str, Any]:
        """``values`` batched as ``SyncVectorEnv`` batches info: each key beside its mask ``_key``;
        the rows outside ``mask`` (None: every row reports) zeroed."""
        info: dict[str, Any] = {}
        for key, value in values.items():
            if mask is None:
                info[key], info[f"_{key}"] = value, self._all
            else:
                info[key], info[f"_{key}"] = _masked(value, mask), mask.copy()
        return info

    def render(self) -> tuple[Any, ...]:
        """Every sub-env's frame (``render_mode="rgb_array"``; None each otherwise), as SyncVectorEnv."""
        if not self._started:
            raise RuntimeError("call reset() before render()")
        return tuple(self._pull(i).render() for i in range(self.num_envs))

    def close_extras(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()

    # -- the sub-envs -----------------------------------------------------------------------
    def set_params(
        self, params: PhysicalParams | Mapping[str, float], indices: Sequence[int] | None = None
    ) -> list[PhysicalParams]:
        """:meth:`TrackingEnv.set_params` on the sub-envs ``indices`` (default: all), mid-episode.

        Returns their new parameters; ``info`` reports them from the next step on."""
        return list(self.call("set_params", params, indices=indices))

    def call(self, name: str, *args: Any, indices: Sequence[int] | None = None, **kwargs: Any) -> tuple[Any, ...]:
        """Call (or read, if not callable) sub-env attribute ``name`` on the sub-envs ``indices``
        (default: all), each brought up to the batch's state first and its state and parameters
        taken back after, so a method such as ``set_params`` acts as on a single env."""
        if name in _VECTOR_ONLY:
            raise ValueError(f"name = {name!r} is invalid here; use the vector env's own {name}()")
        if not self._started:
            raise RuntimeError(f"call reset() before call({name!r})")
        rows = range(self.num_envs) if indices is None else [self._index(i) for i in indices]
        results = []
        for i in rows:
            env = self._pull(i)
            attr = getattr(env, name)
            results.append(attr(*args, **kwargs) if callable(attr) else attr)
            self._push(i)
        self._batch.set_models([env.model for env in self.envs])
        return tuple(results)

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """Sub-env attribute ``name`` of every sub-env, as ``SyncVectorEnv.get_attr``."""
        return self.call(name)

    def _index(self, i: Any) -> int:
        if isinstance(i, (int, np.integer)) and not isinstance(i, (bool, np.bool_)) and 0 <= i < self.num_envs:
            return int(i)
        raise ValueError(f"sub-env index {i!r} is invalid; valid range is [0, {self.num_envs - 1}]")

    @property  # type: ignore[misc]  # read-only, as SyncVectorEnv's: each sub-env owns its generator
    def np_random(self) -> tuple[np.random.Generator, ...]:  # type: ignore[override]
        """Each sub-env's generator (the one its parameters, reference and start are drawn from)."""
        return tuple(env.np_random for env in self.envs)

    @property
    def np_random_seed(self) -> tuple[int, ...]:  # type: ignore[override]
        return tuple(env.np_random_seed for env in self.envs)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        for view in ("_batch", "_qpos", "_qvel", "_x", "_ctrl", "_qfrc", "_warnings", "_ref_flat", "_scn_flat"):
            state.pop(view, None)
        state["_batch_state"] = self._batch.state.copy()
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        batch_state = state.pop("_batch_state")
        self.__dict__.update(state)
        self._ref_flat = self._ref_tables.reshape(self.num_envs * REFERENCE_BLOCK, -1)
        self._scn_flat = self._scn_tables.reshape(self.num_envs * REFERENCE_BLOCK, -1)
        self._make_batch(batch_state)


class PendulumVectorEnv(TrackingVectorEnv):
    """:class:`TrackingVectorEnv` of :class:`~tldr_gym.envs.pendulum.PendulumEnv`."""

    env_cls = PendulumEnv


class AcrobotVectorEnv(TrackingVectorEnv):
    """:class:`TrackingVectorEnv` of :class:`~tldr_gym.envs.two_link.AcrobotEnv`."""

    env_cls = AcrobotEnv


class TwoLinkArmVectorEnv(TrackingVectorEnv):
    """:class:`TrackingVectorEnv` of :class:`~tldr_gym.envs.two_link.TwoLinkArmEnv`."""

    env_cls = TwoLinkArmEnv


def vector_creator(env_cls: type[TrackingEnv]) -> Any:
    """A ``vector_entry_point`` for any TrackingEnv: the generic vector env told its class."""
    return functools.partial(TrackingVectorEnv, env_cls=env_cls)


__all__ = [
    "AcrobotVectorEnv",
    "PendulumVectorEnv",
    "TrackingVectorEnv",
    "TwoLinkArmVectorEnv",
    "vector_creator",
]
