"""What one step of a tldr-gym env computes, written once for the single env and the vector env.

:class:`~tldr_gym.envs.tracking_env.TrackingEnv` (one episode) and
:class:`~tldr_gym.envs.vector.TrackingVectorEnv` (N episodes in lockstep) must give bit for bit the
same observations, rewards, terminations and ``info``; each piece they both compute lives here,
so the two cannot drift:

* :func:`check_step` (the divergence test and the step's acceleration) and :func:`tracking_reward`
  (the tracking error and the reward), on the scalars of one episode: the single env calls them on
  Python floats (cheaper than NumPy on one or two joints), the vector env's Numba kernel
  (:mod:`tldr_gym.envs.vector_kernels`) compiles the same source and calls it per sub-env;
* :func:`real_actions` (the action's dtype check), :func:`actuate` (the realistic actuator,
  friction and disturbance torques), :func:`measure` and :func:`measured_observation` (realistic
  sensing), :func:`joint_torques`, :func:`episode_constants` and :func:`step_info` (the ``info``
  entries): NumPy on arrays of one episode ``(d,)`` or of a batch ``(N, d)``, the same ufuncs on
  the same values in both envs.

Parameter application, the episode's draws (parameters, reference, start, friction coefficients,
disturbance, sensing noise) and the reference and noise tables are the sub-envs' own: the vector
env's sub-envs are single envs that reset themselves, so those are shared by construction.

A change here changes :data:`tldr_gym.envs.vector_kernels.STEP_CORE_HASH` (the kernel's cache key;
the import warns with the new value to set).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from tldr_gym.envs.sensing import quantise
from tldr_gym.physics.friction import FRICTION_VELOCITY, friction_torque

VELOCITY_WEIGHT = 0.1
"""the reward's weight on the squared velocity errors"""
EFFORT_WEIGHT = 1e-3
"""the reward's weight on the squared normalised torques"""
_REAL_KINDS = "fiu"  # NumPy dtype kinds of real numbers: float, signed and unsigned int
_FLOAT64 = np.dtype(np.float64)


def check_step(q: Any, qd: Any, qd0: Any, warned: bool, speed_bound: float, inv_dt: float, qacc: Any) -> bool:
    """Whether a step diverged: MuJoCo raised an instability warning during it (``warned``), an
    angle of ``q`` is not finite, or a speed of ``qd`` is not below ``speed_bound`` (the float after
    ``max_velocity``: ``|q'| <= max_velocity``; a NaN fails). Fills ``qacc`` with the step's
    acceleration ``(qd - qd0) / dt`` first (a diverged step's too)."""
    for j in range(len(qd)):
        qacc[j] = (qd[j] - qd0[j]) * inv_dt
    if warned:
        return True
    for a in q:
        if not abs(a) < math.inf:
            return True
    for v in qd:
        if not abs(v) < speed_bound:
            return True
    return False


def tracking_reward(q: Any, qd: Any, ref_q: Any, ref_qd: Any, tracked: Any, effort: Any, err: Any) -> float:
    """The step's reward ``-(|e|^2 + VELOCITY_WEIGHT |e'|^2 + EFFORT_WEIGHT |u / limit|^2)``; fills
    ``err`` with the tracked joints' angle errors, wrapped to [-pi, pi).

    ``q``, ``qd``: the state after the step; ``ref_q``, ``ref_qd``: the reference there, one per
    tracked joint (``tracked``: their indices); ``effort``: the squared normalised torques
    ``(u / limit) ** 2`` (C's ``pow``: Python's ``**``, NumPy's ``float_power``). Sums run left to
    right."""
    cost = vcost = ecost = 0.0
    for t in range(len(tracked)):
        j = tracked[t]
        e = (q[j] - ref_q[t] + math.pi) % (2 * math.pi) - math.pi
        d = qd[j] - ref_qd[t]
        err[t] = e
        cost += e * e
        vcost += d * d
    for u in effort:
        ecost += u
    return -(cost + VELOCITY_WEIGHT * vcost + EFFORT_WEIGHT * ecost)


def speed_bound(max_velocity: float) -> float:
    """The bound :func:`check_step` compares speeds with: the float after ``max_velocity``."""
    return float(np.nextafter(max_velocity, np.inf))


def real_actions(actions: Any) -> np.ndarray:
    """``actions`` as an array of real numbers: as given in a float dtype of at most 8 bytes (float32,
    the action space's, or float64), else converted to float64. A ValueError unless it holds real
    numbers (NumPy would drop an imaginary part, or read a string or a boolean as a number, with at
    most a warning)."""
    a = np.asarray(actions)
    dtype = a.dtype
    if dtype is _FLOAT64 or (dtype.kind == "f" and dtype.itemsize <= 8):
        return a
    if dtype.kind in _REAL_KINDS or (dtype.kind == "O" and all(map(is_real, a.flat))):
        return a.astype(np.float64)
    raise ValueError(f"action must hold real finite numbers, got {a.tolist()!r} of dtype {a.dtype}")


def is_real(value: Any) -> bool:
    """Whether ``value`` is a real number (a bool is not)."""
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, float, np.integer, np.floating))


def actuate(
    tau: np.ndarray,
    fed: np.ndarray,
    v0: np.ndarray,
    row: np.ndarray,
    gain: np.ndarray,
    coef: np.ndarray,
    limits: np.ndarray,
    sensed: bool,
    friction_on: bool,
    disturbance_on: bool,
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """The torques of a step with sensing, friction or disturbance, for one episode or a batch
    (leading axes of every argument but ``limits``).

    ``tau``: the commanded torques, clipped; ``fed``: the ones that reach the actuator (``tau``, or
    the previous command with ``actuation_delay=1``); ``v0``: the velocities before the step;
    ``row``: the step's row of the scenario table (angle, velocity and torque noise, disturbance);
    ``gain``, ``coef``: the episode's actuator gains and Coulomb coefficients. Returns the torques
    that act (``clip(fed * gain + noise)`` with ``sensed``, else ``tau``), ``qfrc_applied``
    (friction + disturbance) and the step's ``info`` entries."""
    n, m = v0.shape[-1], limits.shape[-1]
    extra: dict[str, np.ndarray] = {}
    applied = tau
    if sensed:
        applied = np.minimum(np.maximum(fed * gain + row[..., 2 * n : 2 * n + m], -limits), limits)
        extra["commanded_torque"] = tau.copy()
    friction = friction_torque(v0, coef, FRICTION_VELOCITY)
    disturbance = row[..., 2 * n + m :]
    if friction_on:
        extra["friction_torque"] = friction
    if disturbance_on:
        extra["disturbance_torque"] = disturbance.copy()
    return applied, friction + disturbance, extra


def measure(q: np.ndarray, qd: np.ndarray, row: np.ndarray, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """Realistic sensing's readings of ``(q, qd)`` (one episode or a batch): the angles plus their
    noise rounded to the encoder's count ``resolution``, the velocities plus theirs (``row``: the
    step's row of the scenario table)."""
    n = q.shape[-1]
    return quantise(q + row[..., :n], resolution), qd + row[..., n : 2 * n]


def measured_observation(measured_q: np.ndarray, measured_qd: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """The observation of realistic sensing: cos and sin of the measured angles, the measured
    velocities and the reference (``ref``: the flat reference rows)."""
    return np.concatenate((np.cos(measured_q), np.sin(measured_q), measured_qd, ref), axis=-1)


def actuated_index(actuated: Sequence[int]) -> slice | np.ndarray:
    """The actuated joints as an index of a joint axis: a slice when they are contiguous (faster)."""
    joints = [int(j) for j in actuated]
    if joints == list(range(joints[0], joints[-1] + 1)):
        return slice(joints[0], joints[-1] + 1)
    return np.array(joints, dtype=np.int64)


def joint_torques(applied: np.ndarray, actuated: slice | np.ndarray, n_dof: int) -> np.ndarray:
    """The actuator torques ``applied`` as torques on every joint (zero on the passive ones), a new
    array (``actuated``: :func:`actuated_index`)."""
    if applied.shape[-1] == n_dof:
        return applied.copy()
    torque = np.zeros(applied.shape[:-1] + (n_dof,))
    torque[..., actuated] = applied
    return torque


def episode_constants(gain: np.ndarray, coef: np.ndarray, sensed: bool, friction_on: bool) -> dict[str, np.ndarray]:
    """The per-episode scenario entries of ``info`` (copies): ``actuator_gain`` with realistic
    sensing, ``friction`` (the Coulomb coefficients) with friction."""
    constants: dict[str, np.ndarray] = {}
    if sensed:
        constants["actuator_gain"] = gain.copy()
    if friction_on:
        constants["friction"] = coef.copy()
    return constants


RESET_KEYS = ("params", "true_weights", "reference", "time", "diverged")
"""the task's ``info`` entries of a reset (a step adds the ones of its motion and torques)"""


def step_info(
    params: Any,
    true_weights: np.ndarray,
    reference: np.ndarray,
    time: Any,
    diverged: Any,
    qacc: np.ndarray | None = None,
    applied_torque: np.ndarray | None = None,
    joint_torque: np.ndarray | None = None,
    model_input: np.ndarray | None = None,
    tracking_error: np.ndarray | None = None,
    every: np.ndarray | None = None,
) -> dict[str, Any]:
    """The task's ``info`` entries, in their order: a reset's five (``params`` to ``diverged``),
    a step's ten. The caller passes the arrays ``info`` may keep (copies, or read-only shares).

    With ``every`` (a step of the vector env: the mask of every sub-env), each key comes beside
    its mask ``_key``, as Gymnasium batches info (a literal: a loop over the keys cost the vector
    env's step 3 us)."""
    if every is not None:
        return {
            "params": params,
            "_params": every,
            "true_weights": true_weights,
            "_true_weights": every,
            "reference": reference,
            "_reference": every,
            "time": time,
            "_time": every,
            "diverged": diverged,
            "_diverged": every,
            "qacc": qacc,
            "_qacc": every,
            "applied_torque": applied_torque,
            "_applied_torque": every,
            "joint_torque": joint_torque,
            "_joint_torque": every,
            "model_input": model_input,
            "_model_input": every,
            "tracking_error": tracking_error,
            "_tracking_error": every,
        }
    info = {"params": params, "true_weights": true_weights, "reference": reference, "time": time, "diverged": diverged}
    if qacc is not None:
        info["qacc"] = qacc
        info["applied_torque"] = applied_torque
        info["joint_torque"] = joint_torque
        info["model_input"] = model_input
        info["tracking_error"] = tracking_error
    return info


__all__ = [
    "EFFORT_WEIGHT",
    "RESET_KEYS",
    "VELOCITY_WEIGHT",
    "actuate",
    "actuated_index",
    "check_step",
    "episode_constants",
    "is_real",
    "joint_torques",
    "measure",
    "measured_observation",
    "real_actions",
    "speed_bound",
    "step_info",
    "tracking_reward",
]
