"""Swing-up and balance with any inverse-dynamics model: energy shaping, then LQR at the top.

One interface reads what the laws need off the model ``y = f(q, q', q'')`` (the project's models
all predict every joint's torque from ``x = (sin q, cos q, q', q'')``), the same way for every
method (:class:`ModelDynamics`):

- the mass matrix ``M(q)``: the model's response to unit accelerations at zero velocity,
  ``M e_j = f(q, 0, e_j) - f(q, 0, 0)``;
- the gravity torque ``g(q) = f(q, 0, 0)`` and the bias ``h(q, q') = f(q, q', 0)`` (gravity,
  Coriolis and damping);
- the potential energy ``P(q) = int_0^1 g(s q) . q ds`` along the straight path from hanging
  (Gauss-Legendre, :data:`GAUSS_NODES` nodes): exact for a model whose gravity torque is a
  gradient, as every rigid-body model's is; no method's physical parameters are read;
- the linearisation at upright (finite differences of ``g`` and of ``h`` in ``q'``) for LQR, whose
  gains python-control's ``lqr`` designs.

Two strategies. ``"energy"`` (the pendulum's): Astrom and Furuta's (2000) pumping,
``tau = sat(k (E_top - E) q')`` plus the model's damping torque, with a kick at rest; near upright
(the LQR cost ``x' S x`` below :attr:`SwingupController.capture`) LQR designed from the model at
that moment, back to pumping if the state leaves. ``"plan"`` (the acrobot's, whose LQR captures
only a few hundredths of a radian within its torque limit, docs/swingup.md): an iLQR plan on the
model (:mod:`tldr_gym.controllers.trajectory`) to upright with a hold at the end, time-varying
LQR about it ending in the top's discrete LQR, replans that keep its arrival; an adaptive model
first swings on the collocated energy law (``a2 = -kp q2 - kd q2' + k q1' (E - E_top)`` through
partial feedback linearisation, ``tau = alpha a2 + beta`` from the passive row) with its prior.

The model adapts online from the episode's transitions as in tracking (``observe``): the first
swings are made with the prior model and excite it. A model whose mass matrix is not positive
definite at the state, or whose outputs are not finite, gets the damping law for that step
(``tau = -fallback_damping q'`` on the actuated joints), counted in
:attr:`SwingupController.fallbacks` and warned once per episode: never a NaN torque.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from tldr_gym.controllers.adaptation import FixedModel, OnlineModel, TrueModel
from tldr_gym.controllers.estimation import TransitionEstimator, check_measured
from tldr_gym.controllers.tracking import feed_transition
from tldr_gym.controllers.trajectory import ModelPlant, Plan, backward_pass, ilqr
from tldr_gym.envs.tracking_env import wrap_angle

GAUSS_NODES = 8
"""nodes of the potential's path integral (exact for trigonometric gravity torques of a two-link
chain to about 1e-7 relative)"""
FINITE_STEP = 1e-4
"""step of the linearisation's central differences (rad, rad/s)"""


STRATEGIES = ("energy", "plan")
"""how the controller swings up: energy pumping (the pendulum's default), or an iLQR plan on the
model followed by time-varying LQR (the acrobot's default)"""


@dataclass(frozen=True)
class PlanningOptions:
    """The planned swing-up's settings (chosen on 4 test episodes of the oracle and the regressor:
    a first step, not a tuned search)."""

    plan_steps: int = 500
    """the first plan's horizon (steps): its last ``hold_steps`` are at upright"""
    hold_steps: int = 150
    iterations: int = 150
    replan_iterations: int = 50
    replan_every: int | None = 50
    """replan from the state every so many steps, warm-started on the plan and keeping its
    arrival (None: only after a fall): an adaptive model's refinements enter the plan"""
    excite_steps: int | None = None
    """energy-pumping steps with the prior model before the first plan (None: 0 for a model that
    does not adapt, 100 otherwise)"""
    swing_weights: tuple[float, ...] = (0.1, 0.1, 0.01, 0.01)
    hold_weights: tuple[float, ...] = (100.0, 100.0, 10.0, 10.0)
    effort_weight: float = 0.01
    track_weights: tuple[float, ...] = (10.0, 10.0, 1.0, 1.0)
    """TVLQR's state weights about the plan (and the top's LQR)"""
    track_effort: float = 0.1
    leave_angle: float = 0.5
    """balancing stops (and a new swing-up starts) past this angle error (rad)"""
    warm_amplitude: float = 10.0
    warm_frequency: float = 0.7
    """the first plan's initial torques: a sinusoid (N m, Hz)"""


RETRY_STEPS = 50
"""after a plan the model could not give, steps before the next attempt (the damping law, or the
old plan, acts meanwhile)"""


class ModelFailed(RuntimeWarning):
    """A swing-up controller's model gave no usable dynamics at some state (once per episode)."""


class Dynamics(NamedTuple):
    """The model's dynamics at one state."""

    mass: np.ndarray
    """M(q), (n, n)"""
    bias: np.ndarray
    """h(q, q') = f(q, q', 0), (n,)"""
    gravity: np.ndarray
    """g(q) = f(q, 0, 0), (n,)"""
    energy: float
    """q'^T M q' / 2 + P(q), P from hanging along the straight path"""


class ModelDynamics:
    """What energy shaping and LQR need, read off an inverse-dynamics model (module docstring)."""

    def __init__(self, model: OnlineModel, n_dof: int, nodes: int = GAUSS_NODES):
        self.model = model
        self.n = int(n_dof)
        s, w = np.polynomial.legendre.leggauss(nodes)
        self._nodes, self._weights = (s + 1) / 2, w / 2

    def _inputs(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        return np.concatenate([np.sin(q), np.cos(q), qd, qdd], axis=-1)

    def _predict(self, x: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            y = np.asarray(self.model.predict_unchecked(x), dtype=np.float64)
        return y.reshape(len(x), self.n)

    def at(self, q: np.ndarray, qd: np.ndarray) -> Dynamics:
        """M, h, g and the energy at ``(q, q')`` (``q`` wrapped first), from one model call."""
        n, q = self.n, wrap_angle(np.asarray(q, dtype=np.float64))
        eye = np.eye(n)
        zeros = np.zeros((1, n))
        path = self._nodes[:, None] * q
        rows_q = np.concatenate([q[None], q[None], np.repeat(q[None], n, 0), path])
        rows_qd = np.concatenate([qd[None], np.zeros((1 + n + len(path), n))])
        rows_qdd = np.concatenate([zeros, zeros, eye, np.zeros((len(path), n))])
        y = self._predict(self._inputs(rows_q, rows_qd, rows_qdd))
        gravity = y[1]
        mass = (y[2 : 2 + n] - gravity).T
        potential = float(self._weights @ (y[2 + n :] @ q))
        return Dynamics(mass, y[0], gravity, 0.5 * float(qd @ mass @ qd) + potential)

    def potential(self, q: np.ndarray) -> float:
        """P(q) from hanging along the straight path (``q`` as given, not wrapped)."""
        q = np.asarray(q, dtype=np.float64)
        path = self._nodes[:, None] * q
        y = self._predict(self._inputs(path, np.zeros_like(path), np.zeros_like(path)))
        return float(self._weights @ (y @ q))

    def linearisation(self, q_top: np.ndarray, actuated: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B)`` of ``x = (q - q_top, q')`` at rest at ``q_top``: ``x' = A x + B u``."""
        n, h = self.n, FINITE_STEP
        q_top = np.asarray(q_top, dtype=np.float64)
        steps = h * np.eye(n)
        rows_q = np.concatenate([q_top[None], q_top + steps, q_top - steps, np.repeat(q_top[None], 2 * n, 0)])
        rows_qd = np.concatenate([np.zeros((1 + 2 * n, n)), steps, -steps])
        zero = np.zeros((len(rows_q), n))
        y = self._predict(self._inputs(rows_q, rows_qd, zero))
        accel = self._predict(self._inputs(np.repeat(q_top[None], n, 0), np.zeros((n, n)), np.eye(n)))
        mass = (accel - y[0]).T
        stiffness = ((y[1 : 1 + n] - y[1 + n : 1 + 2 * n]) / (2 * h)).T  # d g / d q
        damping = ((y[1 + 2 * n : 1 + 3 * n] - y[1 + 3 * n :]) / (2 * h)).T  # d h / d q'
        m_inv = np.linalg.inv(mass)
        a = np.block([[np.zeros((n, n)), np.eye(n)], [-m_inv @ stiffness, -m_inv @ damping]])
        select = np.zeros((n, len(actuated)))
        select[list(actuated), range(len(actuated))] = 1.0
        b = np.vstack([np.zeros((n, len(actuated))), m_inv @ select])
        return a, b


def positive_definite(m: np.ndarray) -> bool:
    if not np.all(np.isfinite(m)):
        return False
    try:
        np.linalg.cholesky(0.5 * (m + m.T))
    except np.linalg.LinAlgError:
        return False
    return True


class SwingupController:
    """Swing a chain up from hanging and balance it upright with an online model (module docstring).

    Parameters
    ----------
    system
        The env's closed-form system (its joints and actuated joints).
    model
        The online inverse-dynamics model (any of the project's: oracle, nominal, regressor,
        TLDR, tldr-rb, MAML, CoDA).
    torque_limits
        The actuators' symmetric limits (N m); commands are clipped to them.
    upright
        Every joint's angle at the goal.
    energy_gain
        The pumping law's gain: ``k`` of the pendulum's ``sat(k (E_top - E) q')`` (N m / (J rad/s)),
        the acrobot's ``kv``.
    capture
        Switch to LQR when the LQR cost ``x' S x`` is below it.
    sensing, estimator
        As :class:`~tldr_gym.controllers.tracking.TrackingController`'s: realistic sensing learns
        from the estimator's transitions of the measurements.
    strategy
        ``"energy"`` (energy pumping, then LQR: the pendulum's default) or ``"plan"`` (iLQR on the
        model, TVLQR, LQR at the top: the acrobot's default); :data:`STRATEGIES`.
    sample_time
        The env's step (s): the planner steps the model's dynamics as the env does.
    planning
        The planned swing-up's settings (:class:`PlanningOptions`).
    """

    def __init__(
        self,
        system: Any,
        model: OnlineModel,
        torque_limits: Sequence[float],
        upright: Sequence[float],
        energy_gain: float | None = None,
        capture: float = 20.0,
        balance_weights: Sequence[float] | None = None,
        effort_weight: float = 1.0,
        spring: tuple[float, float] = (40.0, 10.0),
        fallback_damping: float = 1.0,
        sensing: str = "ideal",
        estimator: TransitionEstimator | None = None,
        strategy: str | None = None,
        sample_time: float = 0.01,
        planning: PlanningOptions | None = None,
    ):
        self.system = system
        self.n_dof = int(system.n_dof)
        self.actuated = tuple(int(j) for j in system.actuated)
        self.limits = np.asarray(torque_limits, dtype=np.float64)
        self.upright = np.asarray(upright, dtype=np.float64)
        if self.upright.shape != (self.n_dof,):
            raise ValueError(f"upright must give one angle per joint ({self.n_dof}), got {list(self.upright)}")
        self.underactuated = len(self.actuated) < self.n_dof
        if self.underactuated and (self.n_dof != 2 or self.actuated != (1,)):
            raise ValueError("energy pumping of an underactuated chain is implemented for the acrobot (elbow actuated)")
        self.model = model
        self.dynamics = ModelDynamics(model, self.n_dof)
        if strategy is None:
            strategy = "plan" if self.underactuated else "energy"
        if strategy not in STRATEGIES:
            raise ValueError(f"strategy = {strategy!r} is invalid; valid are {', '.join(STRATEGIES)}")
        self.strategy = strategy
        if not (math.isfinite(sample_time) and sample_time > 0):
            raise ValueError(f"sample_time = {sample_time!r} is invalid; valid range is (0, inf) s")
        self.planning = planning if planning is not None else PlanningOptions()
        self.plant = ModelPlant(model, self.n_dof, self.actuated, sample_time)
        self.energy_gain = float(energy_gain if energy_gain is not None else (1.0 if self.underactuated else 10.0))
        self.capture = float(capture)
        n = self.n_dof
        self.balance_weights = np.asarray(
            balance_weights if balance_weights is not None else [10.0] * n + [1.0] * n, dtype=np.float64
        )
        self.effort_weight = float(effort_weight)
        self.spring = (float(spring[0]), float(spring[1]))
        self.fallback_damping = float(fallback_damping)
        if sensing not in ("ideal", "realistic"):
            raise ValueError(f"sensing = {sensing!r} is invalid; valid modes are 'ideal', 'realistic'")
        if (sensing == "realistic") != (estimator is not None):
            raise ValueError("sensing='realistic' needs an estimator (estimator_for(env, model)), ideal sensing none")
        self.sensing = sensing
        self.estimator = estimator
        self.allowed_truth: tuple[str, ...] = tuple(getattr(model, "reads", ()))
        self.reset()

    # -- episode ---------------------------------------------------------------------------
    def reset(self, info: Mapping[str, Any] | None = None) -> None:
        if self.estimator is not None:
            info = {} if info is None else info
            check_measured(info, self.allowed_truth, "this controller (sensing='realistic')")
            self.estimator.reset_from(info)
        self.model.reset(info)
        self.fallbacks = 0
        self.balancing = False
        self.steps = 0
        self._lqr: tuple[np.ndarray, np.ndarray] | None = None
        self._lqr_step = -1
        self._top_energy: float | None = None
        self.plan: Plan | None = None
        self.plans = 0
        self._plan_start = 0
        self._plan_goal = self.upright.copy()
        self._balance_k: np.ndarray | None = None
        self._failed_at = -RETRY_STEPS

    def observe(self, info: Mapping[str, Any], predict: bool = False) -> np.ndarray | None:
        """Feed the last step's transition to the model (as a tracking controller's ``observe``)."""
        out = feed_transition(self.model, self.estimator, self.allowed_truth, info, predict)
        if not _fixed(self.model):
            self._top_energy = None  # the model may have changed
        return out

    # -- control ---------------------------------------------------------------------------
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        n = self.n_dof
        if obs.shape != (3 * n,):
            raise ValueError(f"observation must have shape ({3 * n},) (cos q, sin q, q'), got {obs.shape}")
        return self.act(np.arctan2(obs[n : 2 * n], obs[:n]), obs[2 * n :])

    def act(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """The actuated joints' torques (N m) at the state ``(q, q')``."""
        q, qd = np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64)
        if q.shape != (self.n_dof,) or qd.shape != (self.n_dof,):
            raise ValueError(f"state must be q and qd of shape ({self.n_dof},), got {q.shape} and {qd.shape}")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            raise ValueError("state must be finite")
        self.steps += 1
        tau = self._law(q, qd)
        if tau is None or not np.all(np.isfinite(tau)):
            tau = self._fallback(qd)
        else:
            gains = self.model.actuator_gains
            if gains is not None:
                tau = tau / gains
        return np.clip(tau, -self.limits, self.limits)

    def _fallback(self, qd: np.ndarray) -> np.ndarray:
        if self.fallbacks == 0:
            warnings.warn(
                "the swing-up controller's model gave no usable dynamics (a mass matrix that is not positive "
                "definite, or outputs that are not finite): the damping law acts this step (counted in fallbacks)",
                ModelFailed,
                stacklevel=3,
            )
        self.fallbacks += 1
        return -self.fallback_damping * qd[list(self.actuated)]

    def _law(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray | None:
        if self.strategy == "plan":
            return self._planned(q, qd)
        x = np.concatenate([wrap_angle(q - self.upright), qd])
        gain = self._balance_gain(x)
        if gain is not None:
            k, s = gain
            cost = float(x @ s @ x)
            if cost < self.capture or (self.balancing and np.all(np.abs(x[: self.n_dof]) < 0.5)):
                self.balancing = True
                return -k @ x
        self.balancing = False
        d = self.dynamics.at(q, qd)
        if not (positive_definite(d.mass) and np.all(np.isfinite(d.bias)) and math.isfinite(d.energy)):
            return None
        top = self._energy_at_top()
        if top is None:
            return None
        error = d.energy - top
        if self.underactuated:
            return self._acrobot_pump(q, qd, d, error)
        j = self.actuated[0]
        speed = qd[j] if abs(qd[j]) > 1e-3 else 1e-3  # at rest: a kick
        damping = d.bias[j] - d.gravity[j]  # the velocity part of the model's torque
        return np.array([damping - self.energy_gain * error * speed])

    def _acrobot_pump(self, q: np.ndarray, qd: np.ndarray, d: Dynamics, error: float) -> np.ndarray | None:
        m, h = d.mass, d.bias
        alpha = m[1, 1] - m[1, 0] * m[0, 1] / m[0, 0]
        beta = h[1] - m[1, 0] * h[0] / m[0, 0]
        kp, kd = self.spring
        a2 = -kp * float(wrap_angle(q[1])) - kd * qd[1] + self.energy_gain * qd[0] * error
        return np.array([alpha * a2 + beta])

    def _energy_at_top(self) -> float | None:
        if self._top_energy is None:
            top = self.dynamics.potential(self.upright)
            self._top_energy = top if math.isfinite(top) else None
        return self._top_energy

    def _balance_gain(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """LQR ``(K, S)`` from the model near upright (redesigned at most every 20 steps); None far away."""
        if np.any(np.abs(x[: self.n_dof]) > 0.6):
            return None
        if self._lqr is None or self.steps - self._lqr_step >= 20:
            import control

            self._lqr_step = self.steps
            try:
                a, b = self.dynamics.linearisation(self.upright, self.actuated)
                if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
                    return self._lqr
                k, s, _ = control.lqr(a, b, np.diag(self.balance_weights), self.effort_weight * np.eye(b.shape[1]))
                self._lqr = (np.asarray(k), np.asarray(s))
            except (np.linalg.LinAlgError, ValueError, ArithmeticError):
                return self._lqr
        return self._lqr

    # -- the planned swing-up (iLQR on the model, TVLQR on the plan, LQR at the top) ------------
    def _planned(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray | None:
        opts, now = self.planning, self.steps - 1
        if self.balancing:
            error = np.concatenate([wrap_angle(q - self.upright), qd])
            if np.all(np.abs(error[: self.n_dof]) < opts.leave_angle) and self._balance_k is not None:
                return -self._balance_k @ error
            self.balancing, self.plan = False, None  # fell: swing up again
        excite = opts.excite_steps if opts.excite_steps is not None else (0 if _fixed(self.model) else 100)
        if now < excite:  # the first swings with the prior model: data for the model to adapt on
            d = self.dynamics.at(q, qd)
            if not (positive_definite(d.mass) and np.all(np.isfinite(d.bias))):
                return None
            top = self._energy_at_top()
            return None if top is None else self._acrobot_pump(q, qd, d, d.energy - top)
        due = self.plan is None or (
            opts.replan_every is not None
            and now - self._plan_start >= opts.replan_every
            and self._plan_start + len(self.plan.controls) - now > opts.hold_steps + opts.replan_every
        )
        if due and now - self._failed_at >= RETRY_STEPS and not self._replan(q, qd, now):
            self._failed_at = now  # the model gave no plan: keep the old one, retry later
        if self.plan is None:
            return None
        t = now - self._plan_start
        if t >= len(self.plan.controls):
            self.balancing = True
            return -self._balance_k @ np.concatenate([wrap_angle(q - self.upright), qd])  # type: ignore[operator]
        ref = self.plan.states[t]
        x = ref + np.concatenate([wrap_angle(q - ref[: self.n_dof]), qd - ref[self.n_dof :]])
        return self.plan.control(t, x, self.limits)

    def _replan(self, q: np.ndarray, qd: np.ndarray, now: int) -> bool:
        """A new plan from the state, to upright at the old plan's arrival (or ``plan_steps`` on);
        False if the model gives none."""
        import control

        opts, n = self.planning, self.n_dof
        if not positive_definite(self.dynamics.at(q, qd).mass):  # no physical plant to plan on
            return False
        angle = wrap_angle(q)
        if self.plan is None:  # a fresh swing-up: to the nearer of the upright's two angles
            goal_q = self.upright.copy()
            goal_q[0] = math.copysign(math.pi, angle[0]) if self.upright[0] == math.pi else goal_q[0]
            angle = goal_q + wrap_angle(angle - goal_q)
        else:  # the same goal as the plan it refines, the angles continued from that plan's
            goal_q = self._plan_goal
            held = self.plan.states[min(now - self._plan_start, len(self.plan.states) - 1), :n]
            angle = held + wrap_angle(angle - held)
        goal = np.concatenate([goal_q, np.zeros(n)])
        if self.plan is None:
            horizon = opts.plan_steps
            t = np.arange(horizon) * self.plant.dt
            warm = opts.warm_amplitude * np.sin(2 * math.pi * opts.warm_frequency * t)[:, None]
            ref = feedback = None
        else:
            horizon = max(self._plan_start + len(self.plan.controls) - now, opts.hold_steps + 50)
            t0 = now - self._plan_start
            rest, states, gains = self.plan.controls[t0:], self.plan.states[t0:], self.plan.gains[t0:]
            warm = np.zeros((horizon, len(self.actuated)))
            warm[: len(rest)] = rest[:horizon]
            ref = np.repeat(goal[None], horizon + 1, 0)
            ref[: len(states)] = states[: horizon + 1]
            feedback = np.zeros((horizon, len(self.actuated), 2 * n))
            feedback[: len(gains)] = gains[:horizon]
        weights = np.empty((horizon, 2 * n, 2 * n))
        weights[:] = np.diag(opts.swing_weights)
        weights[max(horizon - opts.hold_steps, 0) :] = np.diag(opts.hold_weights)
        effort = opts.effort_weight * np.eye(len(self.actuated))
        plan = ilqr(
            self.plant,
            np.concatenate([angle, qd]),
            warm,
            goal,
            weights,
            effort,
            10 * np.diag(opts.hold_weights),
            self.limits,
            iterations=opts.iterations if self.plan is None else opts.replan_iterations,
            feedback=None if ref is None or feedback is None else (ref, feedback),
        )
        a_goal, b_goal = self.plant.jacobians(goal[None], np.zeros((1, len(self.actuated))))
        track_q, track_r = np.diag(opts.track_weights), opts.track_effort * np.eye(len(self.actuated))
        try:
            k_goal, s_goal, _ = control.dlqr(a_goal[0], b_goal[0], track_q, track_r)
        except (np.linalg.LinAlgError, ValueError, ArithmeticError):
            return False
        a, b = self.plant.jacobians(plan.states[:-1], plan.controls)
        if not (math.isfinite(plan.cost) and np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            return False
        track = np.ascontiguousarray(np.broadcast_to(track_q, (horizon, 2 * n, 2 * n)))
        unbounded = np.full(len(self.actuated), np.inf)
        _, gains, ok = backward_pass(a, b, plan.states, plan.controls, goal, track, track_r, s_goal, 0.0, unbounded)
        if not ok:
            return False
        plan.gains = gains  # TVLQR about the plan, ending in the top's LQR
        self.plan, self._plan_start, self._plan_goal = plan, now, goal_q
        self._balance_k = np.asarray(k_goal)
        self.plans += 1
        return True


def _fixed(model: OnlineModel) -> bool:
    """Whether ``model`` never adapts (the oracle, the nominal model): it needs no excitation."""
    return isinstance(model, (FixedModel, TrueModel))


def swingup_controller(env: Any, model: OnlineModel, **kwargs: Any) -> SwingupController:
    """A :class:`SwingupController` for a swing-up env (:mod:`tldr_gym.envs.swingup`) and an online
    model; in ``sensing="realistic"`` it estimates its transitions from ``measured_info(info)``
    with the env's :func:`~tldr_gym.controllers.estimation.estimator_for`."""
    from tldr_gym.controllers.estimation import env_sensing, estimator_for

    base = getattr(env, "unwrapped", env)
    if not hasattr(base, "upright"):
        raise ValueError(f"{type(base).__name__} is no swing-up env (no upright goal); valid: tldr_gym/*Swingup-v0")
    sensing = env_sensing(env)
    kwargs.setdefault("sensing", sensing)
    if kwargs["sensing"] == "realistic":
        kwargs.setdefault("estimator", estimator_for(env, model))
    kwargs.setdefault("sample_time", base.dt)
    return SwingupController(base.system, model, base.torque_limits, base.upright, **kwargs)
