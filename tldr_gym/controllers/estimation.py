"""The transitions an adaptive controller learns from on a real robot, estimated from measurements.

In ideal sensing the env hands a controller each transition exactly: the model input
``x_k = (sin q_k, cos q_k, q'_k, q''_k)`` with ``q''_k = (q'_{k+1} - q'_k) / dt`` (the explicit
step's acceleration) and the joint torques ``y_k`` that acted during step ``k``. A robot measures
quantised angles, noisy velocities and knows only the torques it commanded.
:class:`TransitionEstimator` rebuilds ``(x_k, y_k)`` from those alone, causally:

* it keeps the last ``window`` measured samples (angles, velocities) and commanded torques;
* once the sample of step ``t`` is in, it emits the transition ``k = t - window // 2``, the one at
  the window's centre: ``q''_k`` is the slope, at ``k + 1/2``, of a least-squares polynomial of
  degree ``order`` through the window's velocities (a centred Savitzky-Golay derivative, which
  estimates the step's forward difference with no lag and a noise gain of about
  ``sqrt(12 / window^3) / dt``); ``q'_k`` is the same fit's value at ``k``; ``q_k`` is the measured
  angle (an encoder's count is already far below the model's sensitivity);
* ``y_k`` is the commanded torque of step ``k`` (of step ``k - actuation_delay`` on a robot whose
  actuators lag a known number of steps) on the actuated joints, 0 on the passive ones.

The price is latency: a transition reaches the model ``window // 2`` steps late (7 steps, 70 ms,
by default), so adaptation after K shots starts that much later. The causal differentiator
:class:`~tldr_gym.controllers.differentiator.CausalDifferentiator` estimates ``q''`` at the newest
sample instead (what a controller would feed forward); for learning, the centred estimate's lower
noise and zero lag are worth the wait.

Works on one episode (samples of shape ``(n,)``) or a batch in lockstep (``(N, n)``).

:meth:`TransitionEstimator.reset_from` and :meth:`TransitionEstimator.observe_info` take an env's
``info`` (its measurements, :func:`~tldr_gym.envs.sensing.measured_info`): what a controller built
for a realistic env (``TrackingController(sensing="realistic")``) and the harness's measured
policies (:mod:`tldr_gym.policies.measured`) both call. :func:`check_measured` refuses an
``info`` that holds the simulator's ground truth.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from typing import Any

import numpy as np

from tldr_gym.envs.sensing import GROUND_TRUTH_KEYS

DEFAULT_WINDOW = 14
DEFAULT_ORDER = 3


def ground_truth_entries(info: Mapping[str, Any], allowed: Collection[str] = ()) -> list[str]:
    """The entries of ``info`` (and of its batched masks ``_key``) that only the simulator knows
    (:data:`~tldr_gym.envs.sensing.GROUND_TRUTH_KEYS`), but those in ``allowed``, sorted."""
    found = {key.lstrip("_") for key in info if key.lstrip("_") in GROUND_TRUTH_KEYS}
    return sorted(found - set(allowed))


def check_measured(
    info: Mapping[str, Any], allowed: Collection[str] = (), who: str = "a policy in realistic sensing"
) -> None:
    """Raise a ValueError naming the ground-truth entries of ``info`` (but ``allowed``): a policy in
    realistic sensing is handed :func:`~tldr_gym.envs.sensing.measured_info` of the env's info."""
    bad = ground_truth_entries(info, allowed)
    if bad:
        raise ValueError(
            f"{who} was handed the simulator's ground truth ({', '.join(repr(k) for k in bad)}), which a "
            "robot cannot measure; pass tldr_gym.envs.measured_info(info): it estimates its transitions "
            "from the measurements itself"
        )


def polynomial_weights(offsets: np.ndarray, at: float, order: int, derivative: int, dt: float) -> np.ndarray:
    """Weights ``h`` with ``sum_i h_i f(t_i)`` the ``derivative``-th derivative at ``at`` of the
    least-squares polynomial of degree ``order`` through samples at ``offsets`` (in steps of ``dt``)."""
    basis = np.vander(np.asarray(offsets, dtype=np.float64) - at, order + 1, increasing=True)
    coefficients = np.linalg.pinv(basis)  # row j: the weights of the coefficient of (t - at)^j
    factorial = float(np.prod(np.arange(1, derivative + 1)))
    return factorial * coefficients[derivative] / dt**derivative


class TransitionEstimator:
    """Estimated transitions ``(x_k, y_k)`` from measured angles, velocities and commanded torques.

    Parameters
    ----------
    n_dof
        Joints of the chain.
    actuated
        The actuated joints (the commanded torques' order).
    dt
        Sample period (s).
    window
        Samples per fit, even, >= 2; transitions come ``window // 2`` steps late. ``window=2``
        (with ``order=1``) is the raw forward difference ``q''_k = (q'_{k+1} - q'_k) / dt`` of the
        measured velocities, one step late: what a filtered regression
        (:mod:`~tldr_gym.controllers.filtering`) learns from.
    order
        Degree of the fitted polynomial, in ``[1, max(1, window - 2)]``.
    actuation_delay
        Steps between a command and the torque it produces (0 or 1), known to the controller.
    """

    def __init__(
        self,
        n_dof: int,
        actuated: Sequence[int],
        dt: float,
        window: int = DEFAULT_WINDOW,
        order: int = DEFAULT_ORDER,
        actuation_delay: int = 0,
    ):
        if isinstance(window, bool) or not isinstance(window, int) or window < 2 or window % 2:
            raise ValueError(f"window = {window!r} is invalid; valid values are even integers >= 2")
        top = max(1, window - 2)
        if isinstance(order, bool) or not isinstance(order, int) or not 1 <= order <= top:
            raise ValueError(f"order = {order!r} is invalid; valid range is integers in [1, {top}]")
        if actuation_delay not in (0, 1) or isinstance(actuation_delay, bool):
            raise ValueError(f"actuation_delay = {actuation_delay!r} is invalid; valid choices are 0, 1 (steps)")
        if not (isinstance(dt, (int, float)) and dt > 0):
            raise ValueError(f"dt = {dt!r} is invalid; valid range is (0, inf) (s)")
        self.n_dof, self.actuated, self.dt = int(n_dof), list(actuated), float(dt)
        self.window, self.order, self.actuation_delay = window, order, actuation_delay
        self.lag = window // 2
        """steps from a transition to the sample that completes its estimate"""
        # the window holds samples k - lag + 1, ..., k + lag: offsets from k
        offsets = np.arange(-self.lag + 1, self.lag + 1)
        self.slope_weights = polynomial_weights(offsets, 0.5, order, 1, self.dt)
        """the weights of ``q''_k`` (oldest sample first), the slope at ``k + 1/2``"""
        self.value_weights = polynomial_weights(offsets, 0.0, order, 0, self.dt)
        """the weights of ``q'_k`` (oldest sample first), the fit's value at ``k``"""
        self.reset()

    def fresh(self) -> TransitionEstimator:
        """A new estimator with these settings and no samples."""
        return TransitionEstimator(
            self.n_dof, self.actuated, self.dt, self.window, self.order, actuation_delay=self.actuation_delay
        )

    @property
    def noise_gain(self) -> float:
        """Std of the ``q''`` estimate per unit std of white velocity noise (1/s)."""
        return float(np.linalg.norm(self.slope_weights))

    def reset(self, q: np.ndarray | None = None, qd: np.ndarray | None = None) -> None:
        """Forget the samples (a new episode); ``q``, ``qd``: the measurements at the env's reset,
        the episode's first sample."""
        self._q: np.ndarray | None = None  # (window, ..., n): oldest first
        self._qd: np.ndarray | None = None
        self._u: np.ndarray | None = None  # (window, ..., n_actuated): commands, oldest first
        self._count = 0
        if q is not None and qd is not None:
            self._add(np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64), None)

    def reset_from(self, info: Mapping[str, Any]) -> None:
        """:meth:`reset` with the measurements of an env's reset ``info`` (``measured_q``,
        ``measured_qd``; without them, no first sample)."""
        if "measured_q" in info and "measured_qd" in info:
            self.reset(info["measured_q"], info["measured_qd"])
        else:
            self.reset()

    def observe_info(self, info: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray] | None:
        """:meth:`update` with the measurements of an env step's ``info`` (``measured_q``,
        ``measured_qd``, ``commanded_torque``): the transition ``window // 2`` steps back, or None."""
        missing = [k for k in ("measured_q", "measured_qd", "commanded_torque") if k not in info]
        if missing:
            raise ValueError(
                f"estimating transitions needs the env's measurements, but info has no {', '.join(missing)}: "
                "make the env with sensing='realistic' and pass measured_info(info) of its step"
            )
        return self.update(info["measured_q"], info["measured_qd"], info["commanded_torque"])

    def _add(self, q: np.ndarray, qd: np.ndarray, command: np.ndarray | None) -> None:
        if self._q is None or self._qd is None:
            self._q = np.zeros((self.window, *q.shape))
            self._qd = np.zeros((self.window, *qd.shape))
        # shift by one sample: the window is a few small arrays, simpler than a ring's bookkeeping
        self._q[:-1], self._qd[:-1] = self._q[1:], self._qd[1:]
        self._q[-1], self._qd[-1] = q, qd
        if command is not None:
            if self._u is None:
                self._u = np.zeros((self.window, *command.shape))
            self._u[:-1] = self._u[1:]
            self._u[-1] = command
        self._count += 1

    def update(self, q: np.ndarray, qd: np.ndarray, command: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Take the measured angles ``q`` and velocities ``qd`` of the newest sample and the torque
        commanded for the step that led to it; return the transition ``window // 2`` steps back as
        ``(x, y)`` (shapes ``(..., 4 n)`` and ``(..., n)``), or None while the window fills."""
        self._add(
            np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64), np.asarray(command, dtype=np.float64)
        )
        if self._count < self.window:
            return None
        assert self._q is not None and self._qd is not None and self._u is not None
        # with the newest sample t, index i of the window holds sample k - lag + 1 + i (k = t - lag);
        # _u[-1] is the command of step t - 1, so that of step k is _u[-lag]
        q_k = self._q[self.lag - 1]
        qd_k = np.tensordot(self.value_weights, self._qd, axes=(0, 0))
        qdd_k = np.tensordot(self.slope_weights, self._qd, axes=(0, 0))
        u_k = self._u[-self.lag - self.actuation_delay]
        x = np.concatenate([np.sin(q_k), np.cos(q_k), qd_k, qdd_k], axis=-1)
        y = np.zeros((*u_k.shape[:-1], self.n_dof))
        y[..., self.actuated] = u_k
        return x, y


DIFFERENCE = {"window": 2, "order": 1}
"""the estimator's settings for a model that filters its regression: raw forward differences"""


def estimator_for(env: Any, model: Any = None) -> TransitionEstimator:
    """The estimator for ``env`` (a tldr-gym env in realistic sensing, or its vector env): its
    joints, step and the actuation delay its sensor model declares (known to the controller).
    For a ``model`` that filters its regression rows (a ``row_filter``), the raw forward
    differences (:data:`DIFFERENCE`); otherwise the centred Savitzky-Golay estimate."""
    one = _single_env(env)
    delay = int(getattr(getattr(one, "sensor", None), "actuation_delay", 0) or 0)
    shape = DIFFERENCE if getattr(model, "row_filter", None) is not None else {}
    return TransitionEstimator(one.n_dof, list(one.system.actuated), one.dt, actuation_delay=delay, **shape)


def realistic_learning(env: Any) -> dict[str, Any]:
    """How a least-squares model of ``env`` learns: in realistic sensing through the regression
    filter (:func:`regression_filter_for`), with the actuators' gains estimated beside the weights
    (prior std: the sensor model's declared ``torque_gain_error`` over sqrt(3), the std of its
    uniform draw; none when it declares 0, nor on a chain with one actuator, where a common scale
    of the weights and the gain fits the same data: the weights absorb it), and its noise
    variance estimated from each episode's rows if ``DEFAULTS.estimate_noise``; in ideal sensing
    from the exact transitions. The keyword arguments of :class:`~tldr_gym.controllers.adaptation.LinearRLSModel`."""
    from tldr_gym.defaults import DEFAULTS

    realistic = env_sensing(env) == "realistic"
    options: dict[str, Any] = {
        "row_filter": regression_filter_for(env),
        "estimate_noise": realistic and DEFAULTS.estimate_noise,
    }
    one = _single_env(env)
    error = float(getattr(getattr(one, "sensor", None), "torque_gain_error", 0.0) or 0.0)
    if realistic and error > 0 and DEFAULTS.estimate_gains and len(one.system.actuated) > 1:
        options.update(actuated=list(one.system.actuated), gain_std=error / math.sqrt(3.0))
    return options


def realistic_noise_var(env: Any, noise_var: float | None) -> float | None:
    """The noise variance (or, estimating it, its floor) a least-squares model of ``env`` is
    built with: ``noise_var`` if given; in realistic sensing ``DEFAULTS.realistic_noise_var``,
    or None (the model's own) when ``DEFAULTS.estimate_noise``; in ideal sensing None."""
    from tldr_gym.defaults import DEFAULTS

    if noise_var is not None or env_sensing(env) != "realistic" or DEFAULTS.estimate_noise:
        return noise_var
    return DEFAULTS.realistic_noise_var


def regression_filter_for(env: Any, bandwidth: float | None = None) -> Any:
    """The :class:`~tldr_gym.controllers.filtering.RegressionFilter` a least-squares model of
    ``env`` learns through in realistic sensing (``bandwidth`` default
    ``DEFAULTS.filter_bandwidth``; None there: no filter); None in ideal sensing."""
    from tldr_gym.controllers.filtering import RegressionFilter
    from tldr_gym.defaults import DEFAULTS

    bandwidth = DEFAULTS.filter_bandwidth if bandwidth is None else bandwidth
    if env_sensing(env) != "realistic" or bandwidth is None:
        return None
    return RegressionFilter(bandwidth, _single_env(env).dt)


def env_sensing(env: Any) -> str:
    """``"realistic"`` for a tldr-gym env (or vector env) with a sensor model, else ``"ideal"``."""
    return "ideal" if getattr(_single_env(env), "sensor", None) is None else "realistic"


def _single_env(env: Any) -> Any:
    base = getattr(env, "unwrapped", env)
    envs = getattr(base, "envs", None)
    return envs[0].unwrapped if envs else base
