"""What a real robot measures: the ``sensing="realistic"`` mode of the tldr-gym envs.

In ``sensing="ideal"`` (the default) an env observes its exact state and applies exactly the
torque it is given. In ``sensing="realistic"`` (:class:`SensorModel` holds the levels):

* joint angles are read by an absolute encoder of ``encoder_bits`` bits: the true angle plus
  white noise of std ``angle_noise`` (the readout's jitter), rounded to the encoder's count
  ``2 pi / 2**encoder_bits`` (:func:`quantise`);
* joint velocities are the true ones plus white noise of std ``velocity_noise``;
* the torque that acts is the commanded one times ``1 + e`` with ``e`` a per-episode gain error
  drawn per actuator from ``U(-torque_gain_error, torque_gain_error)``, plus white noise of std
  ``torque_noise`` times the actuator's torque limit, clipped to the limit (the actuator
  saturates); with ``actuation_delay=1`` the torque acting during step ``t`` is the one commanded
  at step ``t - 1`` (zero at the first step);
* there is no acceleration sensor.

The observation then holds the measured angles and velocities; ``info`` keeps the ground truth
for scoring and adds the measurements (``measured_q``, ``measured_qd``) and the
``commanded_torque``. :func:`measured_info` cuts an ``info`` (single or batched) down to what a
policy on a real robot could know.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

SENSING_MODES = ("ideal", "realistic")

MAX_VELOCITY_NOISE = 1e3
"""the largest ``velocity_noise`` a :class:`SensorModel` takes (rad/s); an env takes at most its
``max_velocity`` (the divergence bound: a noise beyond it hides the whole velocity range)"""

MEASURED_KEYS = ("time", "reference", "diverged", "measured_q", "measured_qd", "commanded_torque")
"""the ``info`` entries a policy may read in realistic sensing (what :func:`measured_info` keeps)"""

GROUND_TRUTH_KEYS = (
    "params",
    "true_weights",
    "qacc",
    "model_input",
    "joint_torque",
    "applied_torque",
    "tracking_error",
    "actuator_gain",
    "friction",
    "friction_torque",
    "disturbance_torque",
)
"""the ``info`` entries only the simulator knows (for scoring and oracles; never a policy's)"""


@dataclass(frozen=True)
class SensorModel:
    """The measurement and actuation errors of ``sensing="realistic"``, with the defaults of a
    research arm. The defaults are typical values, not the datasheet of one robot.

    Valid ranges (a level outside raises a ValueError naming it and its range): ``encoder_bits``
    an integer in ``[4, 32]``; ``angle_noise`` in ``[0, pi]`` rad; ``velocity_noise`` in
    ``[0, MAX_VELOCITY_NOISE = 1e3]`` rad/s, and at most the env's ``max_velocity``;
    ``torque_gain_error`` in ``[0, 1)``; ``torque_noise`` in ``[0, 1]`` (of the torque limit);
    ``actuation_delay`` 0 or 1. Larger noises have no physical meaning and overflow the float
    arithmetic of the measurements."""

    encoder_bits: int = 16
    """bits of the absolute joint encoders: a count of ``2 pi / 2**16 = 9.6e-5`` rad (16-bit
    single-turn absolute encoders are common on research arms; many have 17-20 bits)"""
    angle_noise: float = 5e-5
    """std of the angle readout's white noise before rounding (rad): about half a count, the
    count jitter of an absolute encoder. Valid range ``[0, pi]``: a larger std is no reading"""
    velocity_noise: float = 0.01
    """std of the velocity's white noise (rad/s): the backward difference of two 16-bit readings
    1 ms apart (a 1 kHz servo loop) has a quantisation noise of ``sqrt(2) count / sqrt(12) / 1 ms
    = 0.04`` rad/s; a low-pass filter averaging about 16 of them leaves 0.01 rad/s. Valid range
    ``[0, MAX_VELOCITY_NOISE = 1e3]``, and an env takes at most its ``max_velocity``"""
    torque_gain_error: float = 0.05
    """half-width of the per-episode, per-actuator gain error (fraction): torque constants and
    gear efficiencies differ by a few percent between units and drift with temperature. Valid
    range ``[0, 1)``: a gain ``1 + e`` stays positive"""
    torque_noise: float = 0.005
    """std of the actuator torque's white noise, as a fraction of its torque limit (current
    ripple and sensing noise of the motor drive). Valid range ``[0, 1]``"""
    actuation_delay: int = 0
    """steps between a command and the torque it produces: 0 or 1 (one control period)"""

    def __post_init__(self) -> None:
        bits = self.encoder_bits
        if isinstance(bits, (bool, np.bool_)) or not isinstance(bits, (int, np.integer)) or not 4 <= bits <= 32:
            raise ValueError(f"encoder_bits = {bits!r} is invalid; it must be an integer, valid range is [4, 32]")
        # Bounded levels: a noise beyond them means nothing physically and overflows the floats
        # (an angle noise of 1e304 rad made the encoder count inf and the observation NaN).
        _check_level("angle_noise", self.angle_noise, f"[0, pi = {math.pi!r}] (rad, a standard deviation)", math.pi)
        _check_level(
            "velocity_noise",
            self.velocity_noise,
            f"[0, {MAX_VELOCITY_NOISE!r}] (rad/s, a standard deviation; an env also caps it at its max_velocity)",
            MAX_VELOCITY_NOISE,
        )
        _check_level("torque_gain_error", self.torque_gain_error, "[0, 1) (a fraction)", below=1.0)
        _check_level("torque_noise", self.torque_noise, "[0, 1] (a fraction of the torque limit)", 1.0)
        if self.actuation_delay not in (0, 1) or isinstance(self.actuation_delay, (bool, np.bool_)):
            raise ValueError(f"actuation_delay = {self.actuation_delay!r} is invalid; valid choices are 0, 1 (steps)")

    @property
    def angle_resolution(self) -> float:
        """One encoder count (rad)."""
        return 2 * math.pi / 2**self.encoder_bits


def _check_level(name: str, value: Any, valid: str, at_most: float = math.inf, below: float = math.inf) -> None:
    real = not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, float, np.integer, np.floating))
    if not (real and 0 <= float(value) <= at_most and float(value) < below):
        raise ValueError(f"{name} = {value!r} is invalid; it must be a real number, valid range is {valid}")


def sensor_model(sensing: Any, **levels: Any) -> SensorModel | None:
    """The :class:`SensorModel` of an env's ``sensing`` argument and its levels (None: the default).

    ``sensing="ideal"`` gives None and refuses any level; ``"realistic"`` fills the levels left
    at None with :class:`SensorModel`'s defaults. A ValueError names any bad value."""
    if not isinstance(sensing, str) or sensing not in SENSING_MODES:
        raise ValueError(f"sensing = {sensing!r} is invalid; valid modes are {', '.join(map(repr, SENSING_MODES))}")
    given = {name: value for name, value in levels.items() if value is not None}
    if sensing == "ideal":
        if given:
            name, value = next(iter(given.items()))
            raise ValueError(
                f"{name} = {value!r} is invalid with sensing='ideal'; the sensing levels apply to "
                "sensing='realistic' only (leave them None in ideal sensing)"
            )
        return None
    return SensorModel(**given)


def quantise(q: np.ndarray, resolution: float) -> np.ndarray:
    """``q`` rounded to the nearest multiple of ``resolution`` (an encoder's reading; halves to even)."""
    return np.rint(q / resolution) * resolution  # np.round at 0 decimals calls rint, with more dispatch


def measured_info(info: Mapping[str, Any]) -> dict[str, Any]:
    """The part of an env's ``info`` a policy on a real robot may see.

    Keeps :data:`MEASURED_KEYS` (the time, the reference, the divergence flag, the measured
    angles and velocities and the commanded torque) and drops the ground truth
    (:data:`GROUND_TRUTH_KEYS`: parameters, true weights, accelerations, regression inputs and
    the torques that really acted). Works on a single env's ``info`` and on a
    :class:`~tldr_gym.envs.vector.TrackingVectorEnv`'s batched one (each kept key's mask
    ``_key`` kept beside it; ``final_obs`` kept and ``final_info`` cut the same way). In ideal
    sensing there are no measurement entries: time, reference and divergence remain.
    Copies: changing the result leaves ``info`` as it was."""
    if not isinstance(info, Mapping):
        raise ValueError(f"info = {info!r} is invalid; it must be a mapping (an env's info dict)")
    kept: dict[str, Any] = {}
    for key in MEASURED_KEYS + ("final_obs",):
        for name in (key, f"_{key}"):
            if name in info:
                value = info[name]
                kept[name] = value.copy() if isinstance(value, np.ndarray) else value
    if "final_info" in info:
        final = info["final_info"]
        kept["final_info"] = measured_info(final)
        if "_final_info" in info:
            kept["_final_info"] = np.array(info["_final_info"], copy=True)
    return kept


__all__ = [
    "GROUND_TRUTH_KEYS",
    "MAX_VELOCITY_NOISE",
    "MEASURED_KEYS",
    "SENSING_MODES",
    "SensorModel",
    "measured_info",
    "quantise",
    "sensor_model",
]
