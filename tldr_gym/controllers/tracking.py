"""Tracking controllers: computed torque, collocated PFL for the acrobot, PD, and the PD fallback.

Computed torque (fully actuated chains, every joint tracked):

.. math::
   v = \\ddot q_{ref} + K_d (\\dot q_{ref} - \\dot q) + K_p\\, \\mathrm{wrap}(q_{ref} - q), \\qquad
   \\tau = f(q, \\dot q, v)

with ``f`` any inverse-dynamics model (:class:`~tldr_gym.meta.base.Predictor` on the input
``x = (sin q, cos q, q', q'')``). With the true ``f`` the error obeys ``e'' + K_d e' + K_p e = 0``.

Collocated partial feedback linearisation (Spong 1995; the acrobot, elbow actuated and tracked):
the model's two rows are ``(tau_1, tau_2) = f(q, q', (a_1, v))`` with ``tau_1 = 0`` (the
shoulder is passive). Row 1 is solved for the shoulder acceleration ``a_1`` by Newton steps with a
finite-difference slope (row 1 is affine in ``a_1`` for rigid bodies, so one step is exact for
the true model and nearly so for a learned one); row 2 at ``(a_1, v)`` is the elbow torque.

A model output that is not finite (or a PFL solve that fails) makes the controller apply the PD
law for that step instead and count it in :attr:`TrackingController.fallbacks`: no NaN torque
ever reaches the env.

Sensing: in ``sensing="ideal"`` the controller learns from the transitions the env's ``info``
hands it (``model_input``, ``joint_torque``). A controller for an env in ``sensing="realistic"``
(:func:`~tldr_gym.controllers.baselines.make_controller` builds one for such an env) owns a
:class:`~tldr_gym.controllers.estimation.TransitionEstimator` and estimates its transitions from
the measurements itself: hand it ``measured_info(info)``; an ``info`` holding the simulator's
ground truth is refused (ValueError), as is, in ideal sensing, an ``info`` without the transition
or with a realistic env's measurements.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tldr_gym.controllers.adaptation import OnlineModel
from tldr_gym.controllers.estimation import TransitionEstimator, check_measured
from tldr_gym.controllers.gains import Gains, design_gains
from tldr_gym.controllers.law_kernels import commands, kernel_gains, limited, model_inputs
from tldr_gym.defaults import DEFAULTS
from tldr_gym.physics.system import DynamicalSystem


@dataclass(frozen=True)
class ControlLaw:
    """A registered tracking law: which chains it applies to and the torque it computes.

    ``torque(controller, q, qd, v)`` returns the actuated joints' torques for the commanded
    acceleration ``v`` of the tracked joints, or None when the model gives nothing usable (the
    controller then applies PD for that step and counts a fallback)."""

    name: str
    needs_model: bool
    check: Callable[[TrackingController], None]
    """raises ValueError when the law cannot drive the controller's chain"""
    torque: Callable[[TrackingController, np.ndarray, np.ndarray, np.ndarray], np.ndarray | None]
    description: str = ""


#: name -> control law, in registration order (:func:`register_law`)
LAWS: dict[str, ControlLaw] = {}


def register_law(law: ControlLaw) -> ControlLaw:
    if law.name in LAWS:
        raise ValueError(f"control law {law.name!r} is already registered")
    LAWS[law.name] = law
    return law


def law_names() -> tuple[str, ...]:
    return tuple(LAWS)


def get_law(name: str) -> ControlLaw:
    if name not in LAWS:
        raise ValueError(f"unknown control law {name!r}; valid laws are {', '.join(LAWS)}")
    return LAWS[name]


def default_pd_gains(system: DynamicalSystem, gains: Gains, joints: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """PD gains in torque units (N m/rad, N m s/rad): the error-dynamics gains scaled by the
    diagonal of the nominal mass matrix at ``q = 0``."""
    nominal = system.distribution.mean()
    m = system.mass_matrix(nominal, np.zeros(system.n_dof))
    inertia = np.array([m[j, j] for j in joints])
    return gains.kp * inertia, gains.kd * inertia


class TrackingController:
    """Track a reference with an online inverse-dynamics model (or PD alone).

    Parameters
    ----------
    system
        The closed-form system of the env (its ``n_dof`` and ``actuated`` joints; its nominal
        parameters set the PD gains).
    model
        The online model (:mod:`tldr_gym.controllers.adaptation`); None for PD only.
    tracked_joints
        The joints whose reference is tracked (the env's ``tracked_joints``).
    torque_limits
        Symmetric limits of the actuated joints' torques (N m); the output is clipped to them.
    gains
        Error-dynamics gains of the tracked joints (default: :func:`design_gains` at
        ``bandwidth``).
    law
        ``"computed_torque"``, ``"pfl"`` or ``"pd"``; default: computed torque when every joint
        is actuated, PFL otherwise, PD when ``model`` is None.
    pd_gains
        ``(kp, kd)`` in torque units for the PD law and the fallback (default:
        :func:`default_pd_gains`).
    newton_steps
        Maximum Newton steps of the PFL solve.
    sample_time
        The control period ``dt`` (s) of a semi-implicit Euler simulation (the tldr-gym envs):
        the velocity reference is taken at the midpoint, ``q'_ref - dt/2 q''_ref``, which makes
        the sampled loop follow the reference to ``O(dt^3)`` per step with the true model
        (the continuous-time law leaves a steady error of order ``dt K_d q''_ref / K_p``).
        0 or None: the continuous-time law.
    sensing
        ``"ideal"``: :meth:`observe` learns from the env's exact transitions (``info["model_input"]``,
        ``info["joint_torque"]``). ``"realistic"``: from transitions ``estimator`` rebuilds from the
        measurements (``measured_info(info)``: ``measured_q``, ``measured_qd``,
        ``commanded_torque``); an ``info`` with ground truth the model may not read is an error.
    estimator
        The transition estimator of realistic sensing (default: one for the chain at
        ``sample_time``, no actuation delay; :func:`~tldr_gym.controllers.estimation.estimator_for`
        gives an env's). None in ideal sensing.
    """

    def __init__(
        self,
        system: DynamicalSystem,
        model: OnlineModel | None,
        tracked_joints: Sequence[int],
        torque_limits: Sequence[float],
        gains: Gains | None = None,
        bandwidth: float = DEFAULTS.bandwidth,
        law: str | None = None,
        pd_gains: tuple[np.ndarray, np.ndarray] | None = None,
        newton_steps: int = 3,
        sample_time: float | None = None,
        sensing: str = "ideal",
        estimator: TransitionEstimator | None = None,
    ):
        self.system = system
        self.n_dof = int(system.n_dof)
        self.actuated = tuple(int(j) for j in system.actuated)
        self.tracked = tuple(int(j) for j in tracked_joints)
        self.limits = np.asarray(torque_limits, dtype=np.float64)
        if self.limits.shape != (len(self.actuated),):
            raise ValueError(
                f"torque_limits must have one entry per actuated joint {self.actuated}, got {list(self.limits)}"
            )
        if law is None:
            law = "pd" if model is None else ("computed_torque" if len(self.actuated) == self.n_dof else "pfl")
        spec = get_law(law)
        if spec.needs_model and model is None:
            raise ValueError(f"law {law!r} needs a model")
        self.model = model
        spec.check(self)
        self.law = law
        self._law = spec
        self._all_actuated = self.actuated == tuple(range(self.n_dof))
        self.gains = gains if gains is not None else design_gains(len(self.tracked), bandwidth)
        if self.gains.n_joints != len(self.tracked):
            raise ValueError(f"gains are for {self.gains.n_joints} joints, {len(self.tracked)} are tracked")
        if pd_gains is None:
            pd_gains = default_pd_gains(system, self.gains, self.actuated)
        self.pd_kp, self.pd_kd = (np.asarray(g, dtype=np.float64).reshape(len(self.actuated)) for g in pd_gains)
        self._tracked = np.array(self.tracked, dtype=np.int64)
        self._obs_shape = (3 * self.n_dof + 3 * len(self.tracked),)
        self._no_torques = np.full((1, len(self.actuated)), math.nan)  # a law that gives none: the PD fallback
        self.newton_steps = int(newton_steps)
        if sample_time is not None and not (np.isfinite(sample_time) and sample_time >= 0):
            raise ValueError(f"sample_time = {sample_time!r} is invalid; valid range is [0, inf) s or None")
        self.sample_time = float(sample_time or 0.0)
        self.sensing = "ideal"
        self.estimator: TransitionEstimator | None = None
        self.allowed_truth: tuple[str, ...] = tuple(getattr(model, "reads", ()))
        """the ground-truth ``info`` entries the model reads by definition (the oracle's)"""
        if sensing == "realistic":
            self.measure(estimator)
        elif sensing != "ideal":
            raise ValueError(f"sensing = {sensing!r} is invalid; valid modes are 'ideal', 'realistic'")
        elif estimator is not None:
            raise ValueError("estimator is for sensing='realistic'; an ideal-sensing controller reads the transitions")
        self.reset()

    def measure(self, estimator: TransitionEstimator | None = None) -> None:
        """Switch to realistic sensing: from now on, transitions are estimated by ``estimator``
        (default: one for the chain at ``sample_time``) from the measurements."""
        if estimator is None:
            if self.sample_time <= 0:
                raise ValueError(
                    "sensing='realistic' needs the sample time (sample_time > 0) to estimate transitions, "
                    "or an estimator; make_controller(env, model) sets both for an env"
                )
            estimator = TransitionEstimator(self.n_dof, self.actuated, self.sample_time)
        if estimator.n_dof != self.n_dof or list(estimator.actuated) != list(self.actuated):
            raise ValueError(
                f"the estimator is for {estimator.n_dof} joints actuated at {list(estimator.actuated)}; "
                f"the controller's chain has {self.n_dof} actuated at {list(self.actuated)}"
            )
        self.sensing = "realistic"
        self.estimator = estimator

    # -- episode ---------------------------------------------------------------------------
    def reset(self, info: Mapping[str, Any] | None = None) -> None:
        """Start an episode: the model back to its prior (the oracle reads the episode's true
        weights from the reset ``info``), counters to zero. In realistic sensing ``info`` is the
        reset's ``measured_info`` (its measurements are the estimator's first sample)."""
        if self.estimator is not None:
            info = {} if info is None else info
            check_measured(info, self.allowed_truth, "this controller (sensing='realistic')")
            self.estimator.reset_from(info)
        if self.model is not None:
            self.model.reset(info)
        self._fallbacks = np.zeros(1, dtype=np.int64)
        self.steps = 0
        # the gains and half the sample time as the kernels take them (read at every reset: a
        # changed attribute counts)
        self._kernel_gains = kernel_gains(self.gains.kp, self.gains.kd, self.pd_kp, self.pd_kd)
        self._half_dt = 0.5 * self.sample_time
        self._a1 = 0.0

    def observe(self, info: Mapping[str, Any], predict: bool = False) -> np.ndarray | None:
        """Feed the transition of the last env step (its ``info``) to the online model.

        With ``predict``, return the model's prediction (m,) of the step's joint torques made
        before it learns from them (the closed-loop score; the model evaluates its features once
        for both), or None when the step is not fed (no model, or a diverged step).

        In realistic sensing ``info`` is ``measured_info`` of the step's: the transition fed is
        the estimator's (``window // 2`` steps back; None while its window fills)."""
        return feed_transition(self.model, self.estimator, self.allowed_truth, info, predict)

    # -- control ---------------------------------------------------------------------------
    def act(self, q: np.ndarray, qd: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """The actuated joints' torques (N m) for state ``(q, qd)`` (each ``(n_dof,)``) and the
        tracked joints' reference ``(3, k)`` (angle, velocity, acceleration)."""
        q = np.asarray(q, dtype=np.float64)
        qd = np.asarray(qd, dtype=np.float64)
        ref = np.asarray(reference, dtype=np.float64)
        if q.shape != (self.n_dof,) or qd.shape != (self.n_dof,):
            raise ValueError(f"state must be q and qd of shape ({self.n_dof},), got {q.shape} and {qd.shape}")
        k = len(self.tracked)
        if ref.shape != (3, k):
            raise ValueError(f"reference must have shape (3, {k}), got {ref.shape}")
        # the observation's layout (cos q, sin q, q', reference), with q itself beside it
        obs = np.concatenate([np.cos(q), np.sin(q), qd, ref.reshape(-1)])
        return self._act(obs, q)

    def act_observation(self, obs: np.ndarray) -> np.ndarray:
        """:meth:`act` from an env observation ``(cos q, sin q, q', q_ref, q'_ref, q''_ref)``."""
        obs = np.ascontiguousarray(obs, dtype=np.float64)
        if obs.shape != self._obs_shape:
            raise ValueError(f"observation must have shape {self._obs_shape}, got {obs.shape}")
        n = self.n_dof
        return self._act(obs, np.arctan2(obs[n : 2 * n], obs[:n]))  # NumPy's arctan2 is not always math.atan2's

    __call__ = act_observation

    def _act(self, obs: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The torques for an observation ``obs`` (obs_dim,) and its angles ``q`` (n_dof,): the
        tracking terms and the fallback in :mod:`~tldr_gym.controllers.law_kernels`, the batched
        controller's arithmetic on a batch of one."""
        self.steps += 1
        pd, v, bad = commands(obs[None], q[None], self._tracked, self._half_dt, self._kernel_gains)
        if bad >= 0:
            raise ValueError("state and reference must be finite")
        law = self._law
        if not law.needs_model:
            return limited(pd, pd, self.limits, self._fallbacks)[0]
        n = self.n_dof
        tau = law.torque(self, q, obs[2 * n : 3 * n], v[0])
        if tau is None:
            return limited(self._no_torques, pd, self.limits, self._fallbacks)[0]
        torques = np.asarray(tau, dtype=np.float64).reshape(1, -1)
        if torques.shape != self._no_torques.shape:
            raise ValueError(f"the law must give {self._no_torques.shape[1]} actuated torques, got {torques.shape[1]}")
        gains = self.model.actuator_gains  # type: ignore[union-attr]
        if gains is not None:  # command what makes the believed actuators produce tau
            torques = torques / gains
        return limited(torques, pd, self.limits, self._fallbacks)[0]

    @property
    def fallbacks(self) -> int:
        """PD fallbacks this episode (a model output that is not finite, or a PFL solve that failed)."""
        return int(self._fallbacks[0])

    def _computed_torque(self, q, qd, v) -> np.ndarray | None:
        x = model_inputs(q[None], qd[None], v[None])[0]
        with np.errstate(all="ignore"):
            y = self.model.predict_unchecked(x)  # type: ignore[union-attr]
        if y.shape != (self.n_dof,):
            raise ValueError(f"the model must predict {self.n_dof} joint torques, got shape {y.shape}")
        return y if self._all_actuated else y[list(self.actuated)]

    def _pfl(self, q, qd, v) -> np.ndarray | None:
        predict = self.model.predict_unchecked  # type: ignore[union-attr]
        v2 = float(v[0])
        sq, cq = np.sin(q), np.cos(q)
        head = np.concatenate([sq, cq, qd])

        def rows(a1s: Sequence[float]) -> np.ndarray:
            x = np.empty((len(a1s), 8))
            x[:, :6] = head
            x[:, 6] = a1s
            x[:, 7] = v2
            with np.errstate(all="ignore"):  # one row as a vector: the model's cheaper one-point call
                y = np.asarray(predict(x[0] if len(a1s) == 1 else x), dtype=np.float64).reshape(len(a1s), -1)
            if y.shape != (len(a1s), 2):
                raise ValueError(f"PFL needs a model of both rows (N, 2), got shape {y.shape}")
            return y

        h = 1.0
        a0 = self._a1 if math.isfinite(self._a1) else 0.0
        y = rows([a0, a0 + h])
        f0, f1 = y[0, 0], y[1, 0]
        a, fa = a0, f0
        for _ in range(max(self.newton_steps, 1)):
            slope = (f1 - f0) / h
            if not (math.isfinite(slope) and abs(slope) > 1e-9 and math.isfinite(fa)):
                return None
            a_new = a - fa / slope
            ya = rows([a_new])[0]
            if not np.all(np.isfinite(ya)):
                return None
            h, f0, f1 = a_new - a, fa, ya[0]
            a, fa = a_new, ya[0]
            if abs(fa) <= 1e-8 or abs(h) < 1e-12:
                break
        self._a1 = a
        return np.array([ya[1]])


def feed_transition(
    model: OnlineModel | None,
    estimator: TransitionEstimator | None,
    allowed_truth: Sequence[str],
    info: Mapping[str, Any],
    predict: bool = False,
) -> np.ndarray | None:
    """Feed the transition of the last env step (its ``info``) to ``model``: from the env's exact
    transition in ideal sensing (``estimator`` None), from ``estimator``'s estimate of the
    measurements in realistic sensing (``info`` is then ``measured_info`` of the step's; any
    ground truth but ``allowed_truth`` is refused). With ``predict``, the model's prediction of the
    step's torques made before it learns from them, or None when the step is not fed (no model,
    a diverged step, the estimator's window still filling). What every controller's ``observe`` does."""
    if estimator is not None:
        check_measured(info, allowed_truth, "this controller (sensing='realistic')")
        if model is None:
            return None
        transition = estimator.observe_info(info)
        if transition is None or info.get("diverged", False):
            return None
        x, y = transition
    else:
        # a diverged step's transition (a huge or NaN acceleration) is not data
        if model is None or info.get("diverged", False):
            return None
        if "model_input" not in info or "measured_q" in info:
            raise ValueError(_not_ideal(info))
        x, y = info["model_input"], info["joint_torque"]
    if predict:
        return model.predict_and_observe(x, y, info)
    model.observe(x, y, info)
    return None


def _not_ideal(info: Mapping[str, Any]) -> str:
    if "measured_q" in info:
        return (
            "this controller senses ideally (it learns from info['model_input'] and info['joint_torque']), "
            "but was handed the info of an env in realistic sensing (it has 'measured_q'), whose transitions "
            "are the simulator's ground truth; build the controller for the env (make_controller(env, model) "
            "or TrackingController(..., sensing='realistic')) and pass measured_info(info): it estimates its "
            "transitions from the measurements itself"
        )
    return (
        "info has no 'model_input': an ideal-sensing controller learns from the env step's info "
        "(info['model_input'], info['joint_torque']); pass the step's info as the env returns it"
    )


def _check_computed_torque(c: TrackingController) -> None:
    if c.tracked != tuple(range(c.n_dof)) or len(c.actuated) != c.n_dof:
        raise ValueError("computed torque needs every joint actuated and tracked; use law='pfl'")


def _check_pfl(c: TrackingController) -> None:
    if c.n_dof != 2 or c.actuated != (1,) or c.tracked != (1,):
        raise ValueError("collocated PFL is implemented for a two-link chain with the elbow actuated and tracked")


def _check_pd(c: TrackingController) -> None:
    if c.tracked != c.actuated:
        raise ValueError("the PD law needs the tracked joints to be the actuated ones")


register_law(
    ControlLaw(
        "computed_torque",
        True,
        _check_computed_torque,
        TrackingController._computed_torque,
        "tau = f(q, q', v): every joint actuated and tracked",
    )
)
register_law(
    ControlLaw(
        "pfl",
        True,
        _check_pfl,
        TrackingController._pfl,
        "collocated partial feedback linearisation: the acrobot's elbow",
    )
)
register_law(ControlLaw("pd", False, _check_pd, lambda c, q, qd, v: None, "PD on the tracked joints, no model"))
