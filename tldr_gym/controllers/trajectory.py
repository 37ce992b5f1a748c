"""Trajectory optimisation on any inverse-dynamics model: iLQR with box-limited torques.

:class:`ModelPlant` is the discrete forward dynamics a model implies, stepped as the envs step
(semi-implicit Euler at their ``dt``): ``q'' = M(q)^-1 (S u - h(q, q'))`` with ``M`` the model's
response to unit accelerations at the state and ``h = f(q, q', 0)`` (exact for every model
affine in ``q''``, as rigid bodies are; for another model, its secant at zero and one). The
Jacobians of a step are central differences of a batch of steps (one model call for the whole
trajectory).

:func:`ilqr` is iterative LQR (Li and Todorov 2004; Tassa et al. 2012's regularisation and line
search, the six step sizes rolled out in one batch), with the torques clamped to their limits in
the forward pass and the feedback of a clamped step zeroed (the "clamped" box iLQR). Its
backward pass is a Numba kernel. The plan's gains are the time-varying LQR that keeps a run of
the true system on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from tldr_gym.compiled import notice_compilation
from tldr_gym.controllers.adaptation import OnlineModel

notice_compilation()  # a line on stderr when the backward pass compiles (Numba's cache is cold)

STEP_SIZES = np.array([1.0, 0.5, 0.25, 0.1, 0.03, 0.01])
"""the line search's step sizes, rolled out together"""
FINITE_STEP = 1e-5
"""the Jacobians' central-difference step (rad, rad/s, N m)"""


class ModelPlant:
    """The envs' step ``x' = F(x, u)`` with the forward dynamics of an inverse-dynamics model."""

    def __init__(self, model: OnlineModel, n_dof: int, actuated: tuple[int, ...], dt: float):
        self.model = model
        self.n = int(n_dof)
        self.dt = float(dt)
        self.select = np.zeros((self.n, len(actuated)))
        self.select[list(actuated), range(len(actuated))] = 1.0
        self._unit = np.eye(self.n)

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The next states ``(B, 2n)`` of states ``x (B, 2n)`` under torques ``u (B, m)`` (NaN where
        the model's mass matrix is singular or its outputs are not finite)."""
        n, b = self.n, len(x)
        q, qd = x[:, :n], x[:, n:]
        rows = np.zeros((b, n + 1, 4 * n))
        rows[:, :, :n] = np.sin(q)[:, None]
        rows[:, :, n : 2 * n] = np.cos(q)[:, None]
        rows[:, :, 2 * n : 3 * n] = qd[:, None]
        rows[:, 1:, 3 * n :] = self._unit
        with np.errstate(all="ignore"):
            y = np.asarray(self.model.predict_unchecked(rows.reshape(-1, 4 * n)), dtype=np.float64)
            y = y.reshape(b, n + 1, n)
            bias = y[:, 0]
            mass = np.swapaxes(y[:, 1:] - bias[:, None], 1, 2)
            force = u @ self.select.T - bias
            if n == 2:  # the closed-form inverse: no LinAlgError on a singular matrix, and faster
                det = mass[:, 0, 0] * mass[:, 1, 1] - mass[:, 0, 1] * mass[:, 1, 0]
                qdd: np.ndarray = np.stack(
                    [
                        (mass[:, 1, 1] * force[:, 0] - mass[:, 0, 1] * force[:, 1]) / det,
                        (mass[:, 0, 0] * force[:, 1] - mass[:, 1, 0] * force[:, 0]) / det,
                    ],
                    axis=1,
                )
            elif n == 1:
                qdd = force / mass[:, :, 0]
            else:
                qdd = np.linalg.solve(mass, force[..., None])[..., 0]
            qd_next = qd + self.dt * qdd
            return np.concatenate([q + self.dt * qd_next, qd_next], axis=1)

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B)`` of the step at each ``(x_t, u_t)``: ``(T, d, d)`` and ``(T, d, m)``."""
        t, d = x.shape
        m = u.shape[1]
        h = FINITE_STEP
        k = 2 * (d + m)
        xs = np.repeat(x[None], k, 0)
        us = np.repeat(u[None], k, 0)
        for i in range(d):
            xs[2 * i, :, i] += h
            xs[2 * i + 1, :, i] -= h
        for j in range(m):
            us[2 * (d + j), :, j] += h
            us[2 * (d + j) + 1, :, j] -= h
        f = self.step(xs.reshape(-1, d), us.reshape(-1, m)).reshape(k, t, d)
        diff = (f[0::2] - f[1::2]) / (2 * h)  # (d + m, T, d)
        return np.transpose(diff[:d], (1, 2, 0)), np.transpose(diff[d:], (1, 2, 0))


@dataclass
class Plan:
    """An iLQR solution: the states it predicts, its torques and the gains that keep a run on it."""

    states: np.ndarray
    """(T + 1, d)"""
    controls: np.ndarray
    """(T, m)"""
    gains: np.ndarray
    """(T, m, d): ``u_t = controls_t + gains_t (x - states_t)``"""
    cost: float
    iterations: int
    converged: bool

    def control(self, t: int, x: np.ndarray, limits: np.ndarray) -> np.ndarray:
        """The plan's torques at its step ``t`` for the state ``x``, clamped to ``limits``."""
        return np.clip(self.controls[t] + self.gains[t] @ (x - self.states[t]), -limits, limits)


@njit(cache=True, error_model="numpy")
def backward_pass(a, b, x, u, goal, q, r, qf, mu, limits):  # pragma: no cover - compiled
    """iLQR's backward pass: the feedforward steps ``k (T, m)`` and gains ``K (T, m, d)``, with the
    torques' box handled by clamping (a clamped step's gains are zero); ``ok`` False if a
    ``Q_uu + mu I`` is not positive definite."""
    t_len, d = x.shape[0] - 1, x.shape[1]
    m = u.shape[1]
    k = np.zeros((t_len, m))
    gains = np.zeros((t_len, m, d))
    vx = qf @ (x[t_len] - goal)
    vxx = qf.copy()
    eye = np.eye(m)
    for t in range(t_len - 1, -1, -1):
        # the operands' layouts as they come (strided views): Numba multiplies contiguous and
        # strided arrays by different routines that round differently, and a swing-up plan
        # amplifies the last bit; the committed acrobot results are this arithmetic's
        at, bt = a[t], b[t]
        qx = q[t] @ (x[t] - goal) + at.T @ vx
        qu = r @ u[t] + bt.T @ vx
        va = vxx @ at
        vb = vxx @ bt
        qxx = q[t] + at.T @ va
        quu = r + bt.T @ vb
        qux = bt.T @ va
        reg = quu + mu * eye
        if m == 1:
            if not reg[0, 0] > 0.0:
                return k, gains, False
            kt = -qu / reg[0, 0]
            kk = -qux / reg[0, 0]
        else:
            try:
                np.linalg.cholesky(reg)
            except Exception:  # Numba raises a generic error
                return k, gains, False
            kt = -np.linalg.solve(reg, qu)
            kk = -np.linalg.solve(reg, qux)
        for i in range(m):
            target = u[t, i] + kt[i]
            if target >= limits[i] or target <= -limits[i]:
                kt[i] = min(max(target, -limits[i]), limits[i]) - u[t, i]
                kk[i, :] = 0.0
        k[t] = kt
        gains[t] = kk
        vx = qx + kk.T @ quu @ kt + kk.T @ qu + qux.T @ kt
        vxx = qxx + kk.T @ quu @ kk + kk.T @ qux + qux.T @ kk
        vxx = 0.5 * (vxx + vxx.T)
    return k, gains, True


def trajectory_cost(x, u, goal, q, r, qf) -> np.ndarray:
    """The quadratic cost of each of a batch of trajectories ``x (B, T + 1, d)``, ``u (B, T, m)``
    (``q``: a state weight ``(T, d, d)`` per step; inf where not finite)."""
    e = x - goal
    with np.errstate(all="ignore"):
        cost = (
            0.5 * np.einsum("bti,tij,btj->b", e[:, :-1], q, e[:, :-1])
            + 0.5 * np.einsum("bti,ij,btj->b", u, r, u)
            + 0.5 * np.einsum("bi,ij,bj->b", e[:, -1], qf, e[:, -1])
        )
    cost[~np.isfinite(cost)] = np.inf
    return cost


def ilqr(
    plant: ModelPlant,
    x0: np.ndarray,
    controls: np.ndarray,
    goal: np.ndarray,
    q: np.ndarray,
    r: np.ndarray,
    qf: np.ndarray,
    limits: np.ndarray,
    iterations: int = 100,
    tolerance: float = 1e-5,
    feedback: tuple[np.ndarray, np.ndarray] | None = None,
) -> Plan:
    """The iLQR plan from ``x0`` warm-started at ``controls (T, m)``. It minimises
    ``sum_t (x_t - goal)' q_t (x_t - goal) / 2 + u_t' r u_t / 2 + (x_T - goal)' qf (x_T - goal) / 2``
    under the plant, ``|u| <= limits`` (``q``: ``(d, d)``, or ``(T, d, d)``, a weight per step).
    It stops when a full step improves the cost by less than ``tolerance`` (relative), or after
    ``iterations``. ``feedback``: the states ``(T + 1, d)`` and gains ``(T, m, d)`` of the plan
    the warm start comes from: the first rollout follows them in closed loop (an open-loop
    rollout of an unstable plant drifts off the old plan)."""
    x0 = np.asarray(x0, dtype=np.float64)
    u = np.clip(np.asarray(controls, dtype=np.float64), -limits, limits)
    t_len, m = u.shape
    d = len(x0)
    steps = len(STEP_SIZES)
    q = np.ascontiguousarray(np.broadcast_to(q, (t_len, d, d)), dtype=np.float64)

    def rollout(step: tuple[np.ndarray, np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
        """The plant run from ``x0`` on ``u`` (one trajectory), or on ``u + alpha k + K (x - x_ref)``
        for every step size alpha (``step = (x_ref, k, K)``)."""
        batch = 1 if step is None else steps
        xs = np.empty((batch, t_len + 1, d))
        us = np.repeat(u[None], batch, 0)
        xs[:, 0] = x0
        for t in range(t_len):
            if step is not None:
                x_ref, k, kk = step
                feed = u[t] + STEP_SIZES[:, None] * k[t] + (xs[:, t] - x_ref[t]) @ kk[t].T
                us[:, t] = np.clip(feed, -limits, limits)
            xs[:, t + 1] = plant.step(xs[:, t], us[:, t])
        return xs, us

    if feedback is None:
        xs, us = rollout(None)
    else:
        xs, us = rollout((feedback[0], np.zeros((t_len, m)), feedback[1]))
    x, u = xs[0], us[0]
    cost = float(trajectory_cost(xs, us, goal, q, r, qf)[0])
    kk = np.zeros((t_len, m, d))
    mu, converged, it = 1e-2, False, 0
    if not np.isfinite(cost):
        return Plan(x, u, kk, cost, 0, False)
    for it in range(1, iterations + 1):  # noqa: B007 - the count is the plan's
        a, b = plant.jacobians(x[:-1], u)
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            break
        k, new_gains, ok = backward_pass(a, b, x, u, goal, q, r, qf, mu, limits)
        if not ok:
            mu *= 10
            if mu > 1e6:
                break
            continue
        xs, us = rollout((x, k, new_gains))
        costs = trajectory_cost(xs, us, goal, q, r, qf)
        best = int(np.argmin(costs))
        if costs[best] < cost:
            gain = (cost - costs[best]) / cost
            x, u, cost, kk = xs[best], us[best], float(costs[best]), new_gains
            mu = max(mu / 2, 1e-6)
            if gain < tolerance and best == 0:
                converged = True
                break
        else:
            mu *= 10
            if mu > 1e6:
                converged = True  # no step improves it: a local minimum
                break
    return Plan(x, u, kk, cost, it, converged)
