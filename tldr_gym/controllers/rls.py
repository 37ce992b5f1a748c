"""The recursive least-squares step of :class:`~tldr_gym.controllers.adaptation.LinearRLSModel`,
compiled with Numba.

One kernel serves one episode and a batch of episodes alike (the per-episode model is a batch of
one), so an episode's weights follow the same floating-point operations whether it runs alone or
in lockstep with others. Compiled, a step costs about 2 us for one episode of rank 14 and two
joint torques, where the same dozen NumPy calls on small matrices cost about 15 us (NumPy's
per-call overhead, not arithmetic). The first call in a fresh checkout compiles the kernel (a few
seconds) and caches it beside this file (Numba's ``cache=True``); later processes load it.

The step, for an episode with covariance ``P`` (in units of the noise variance), features ``V``
(m, r) and innovation ``e = y - b(x) - V w`` (m,)::

    S = lambda I + V P V^T,   nis = e^T S^-1 e / noise_var
    reset P to the prior when nis > reset_factor * max(running mean of nis, m)
    K = P V^T S^-1,   w <- w + K e,   P <- sym(P - K V P) / lambda, trace(P) capped

and an update that is not finite is dropped (the episode keeps its weights and covariance).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from tldr_gym.compiled import notice_compilation

notice_compilation()  # a line on stderr when these kernels compile (Numba's cache is cold)


class RLSState:
    """The weights, covariances and counters of ``n`` episodes under one RLS configuration.

    ``w`` (n, r) and ``p`` (n, r, r) (the covariance in units of ``noise_var``) start at the prior;
    per episode, ``n_updates`` counts the fits and steps taken, ``n_resets`` the covariance resets,
    and ``nis_mean`` (valid where ``has_mean``) is the running mean of the normalised innovation
    that a reset is judged against. ``reset_factor`` None never resets. The noise variance, the
    prior covariance in its units and the trace bound are per episode too (``noise_var`` (n,),
    ``p_prior`` (n, r, r), ``max_trace`` (n,)): a model that estimates its noise variance from an
    episode's residuals sets them with :meth:`set_noise`."""

    def __init__(
        self,
        prior_weights: np.ndarray,
        p_prior: np.ndarray,
        n: int,
        forgetting: float,
        noise_var: float,
        reset_factor: float | None,
        shots: int,
        max_trace: float,
    ):
        self.w = np.tile(np.asarray(prior_weights, dtype=np.float64), (n, 1))
        self.p = np.tile(np.asarray(p_prior, dtype=np.float64), (n, 1, 1))
        self.p_prior = self.p.copy()
        self.forgetting = float(forgetting)
        self.noise_var = np.full(n, float(noise_var))
        self.reset_factor = 0.0 if reset_factor is None else float(reset_factor)
        self.shots = int(shots)
        self.max_trace = np.full(n, float(max_trace))
        self.nis_mean = np.zeros(n)
        self.has_mean = np.zeros(n, dtype=bool)
        self.since_reset = np.zeros(n, dtype=np.int64)
        self.n_resets = np.zeros(n, dtype=np.int64)
        self.n_updates = np.zeros(n, dtype=np.int64)
        # the configuration and the per-episode arrays in the kernels' order (the arrays change in
        # place, never replaced: the tuple stays valid)
        self._kernel_state = (
            self.forgetting,
            self.noise_var,
            self.reset_factor,
            self.shots,
            self.p_prior,
            self.max_trace,
            self.nis_mean,
            self.has_mean,
            self.since_reset,
            self.n_resets,
            self.n_updates,
        )

    def set_noise(self, rows: np.ndarray | int, noise_var: np.ndarray | float, p_prior: np.ndarray) -> None:
        """The episodes ``rows`` assume the torque-noise variance ``noise_var``: their prior
        covariance becomes ``p_prior`` (in those units; the trace bound follows it)."""
        self.noise_var[rows] = noise_var
        self.p_prior[rows] = p_prior
        self.max_trace[rows] = np.trace(p_prior, axis1=-2, axis2=-1)

    def fitted(self, rows: np.ndarray | int, w: np.ndarray, p: np.ndarray) -> None:
        """The least-squares fit's weights ``w`` and covariance ``p`` (symmetrised here) for ``rows``."""
        self.w[rows] = w
        self.p[rows] = 0.5 * (p + np.swapaxes(p, -1, -2))
        self.n_updates[rows] += 1

    def step(self, rows: np.ndarray, v: np.ndarray, innovation: np.ndarray) -> None:
        """One RLS step of the episodes ``rows`` (int64, B) with features ``v`` (B, m, r) and
        innovations ``y - b(x) - V(x) w`` (B, m); an update that is not finite is dropped."""
        v = np.ascontiguousarray(v, dtype=np.float64)
        _rls_kernel(self.p, self.w, v, np.ascontiguousarray(innovation, dtype=np.float64), rows, self._kernel_state)

    def predict_and_step(
        self, v: np.ndarray, y: np.ndarray, x: np.ndarray, mask: np.ndarray, bias: np.ndarray | None = None
    ) -> np.ndarray:
        """Every episode's prediction ``V(x) w (+ b(x))`` (n, m) from ``v`` (n, m, r) and the
        optional ``bias`` ``b(x)`` (n, m), then one RLS step towards ``y`` (n, m) for the episodes
        whose transition is data: in ``mask`` (n,) with a finite input ``x`` (n, d) and ``y``; the
        others' predictions are NaN and they do not learn."""
        pred = np.empty(y.shape)
        _predict_and_step_kernel(
            self.p,
            self.w,
            np.ascontiguousarray(v, dtype=np.float64),
            np.ascontiguousarray(y if bias is None else y - bias, dtype=np.float64),
            np.ascontiguousarray(x, dtype=np.float64),
            np.ascontiguousarray(mask, dtype=np.bool_),
            pred,
            self._kernel_state,
        )
        return pred if bias is None else pred + bias


@njit(cache=True, error_model="numpy")
def innovation_inverse(vpv: Any, e: Any, forgetting: float, s_inv: Any) -> float:
    """``S^-1`` of ``S = vpv + lambda I`` into ``s_inv`` (m, m); returns ``e^T S^-1 e``. Closed
    forms for one and two torques, Gauss-Jordan elimination otherwise (``S`` is symmetric
    positive definite: no pivoting). A singular ``S`` gives NaN, which rejects the update."""
    m = vpv.shape[0]
    if m == 1:
        a = vpv[0, 0] + forgetting
        i00 = 1.0 / a if a != 0.0 else math.nan
        s_inv[0, 0] = i00
        return e[0] * (i00 * e[0])
    if m == 2:
        a, b = vpv[0, 0] + forgetting, vpv[0, 1]
        c, d = vpv[1, 0], vpv[1, 1] + forgetting
        det = a * d - b * c
        if det == 0.0:
            det = math.nan
        i00, i01, i10, i11 = d / det, -b / det, -c / det, a / det
        s_inv[0, 0], s_inv[0, 1], s_inv[1, 0], s_inv[1, 1] = i00, i01, i10, i11
        e0, e1 = e[0], e[1]
        return e0 * (i00 * e0 + i01 * e1) + e1 * (i10 * e0 + i11 * e1)
    s = np.empty((m, m))
    for i in range(m):
        for j in range(m):
            s[i, j] = vpv[i, j]
            s_inv[i, j] = 1.0 if i == j else 0.0
        s[i, i] += forgetting
    for i in range(m):
        pivot = s[i, i]
        if pivot == 0.0 or not math.isfinite(pivot):
            pivot = math.nan
        for j in range(m):
            s[i, j] /= pivot
            s_inv[i, j] /= pivot
        for k in range(m):
            if k != i:
                f = s[k, i]
                for j in range(m):
                    s[k, j] -= f * s[i, j]
                    s_inv[k, j] -= f * s_inv[i, j]
    nis = 0.0
    for i in range(m):
        row = 0.0
        for j in range(m):
            row += s_inv[i, j] * e[j]
        nis += e[i] * row
    return nis


@njit(cache=True, error_model="numpy")
def _product(a: Any, b: Any, out: Any) -> None:
    """``out = a @ b`` for small matrices, row by row: rows of ``b`` in the inner loop (axpy loops
    that the compiler vectorises)."""
    for c in range(a.shape[0]):
        for k in range(b.shape[1]):
            out[c, k] = 0.0
        for j in range(a.shape[1]):
            acj = a[c, j]
            for k in range(b.shape[1]):
                out[c, k] += acj * b[j, k]


@njit(cache=True, error_model="numpy")
def _pv_and_vpv(p: Any, v: Any, pvt: Any, vpv: Any) -> None:
    """``(P V^T)^T = V P`` (m, r) into ``pvt`` and ``V P V^T`` (m, m) into ``vpv``, for a symmetric
    ``P``."""
    m, r = v.shape
    _product(v, p, pvt)
    for a in range(m):
        for c in range(m):
            s = 0.0
            for j in range(r):
                s += v[a, j] * pvt[c, j]
            vpv[a, c] = s


@njit(cache=True, error_model="numpy")
def _rls_kernel(P: Any, W: Any, V: Any, E: Any, rows: Any, state: Any) -> None:
    m, r = V.shape[1], V.shape[2]
    scratch = (np.empty((m, r)), np.empty((m, m)), np.empty((m, m)), np.empty((m, r)), np.empty(r), np.empty((r, r)))
    for b in range(rows.shape[0]):
        _step_one(P, W, rows[b], V[b], E[b], state, scratch)


@njit(cache=True, error_model="numpy")
def _predict_and_step_kernel(P: Any, W: Any, V: Any, Y: Any, X: Any, mask: Any, pred: Any, state: Any) -> None:
    n, m, r = V.shape
    scratch = (np.empty((m, r)), np.empty((m, m)), np.empty((m, m)), np.empty((m, r)), np.empty(r), np.empty((r, r)))
    e = np.empty(m)
    for i in range(n):
        valid = mask[i]
        for j in range(X.shape[1]):
            valid = valid and math.isfinite(X[i, j])
        for c in range(m):
            valid = valid and math.isfinite(Y[i, c])
        if not valid:  # not data: no prediction, no update
            for c in range(m):
                pred[i, c] = math.nan
            continue
        for c in range(m):
            s = 0.0
            for a in range(r):
                s += V[i, c, a] * W[i, a]
            pred[i, c] = s
            e[c] = Y[i, c] - s
        _step_one(P, W, i, V[i], e, state, scratch)


@njit(cache=True, error_model="numpy")
def _step_one(P: Any, W: Any, i: int, v: Any, e: Any, state: Any, scratch: Any) -> None:
    """One episode's step: row ``i`` of the state, features ``v`` (m, r), innovation ``e`` (m,);
    ``state`` is :attr:`RLSState._kernel_state`."""
    forgetting, noise_var, reset_factor, shots, p_prior, max_trace = state[:6]
    nis_mean, has_mean, since_reset, n_resets, n_updates = state[6:]
    # Every covariance is exactly symmetric (the prior and the fits are symmetrised, each step
    # mirrors its upper triangle), which lets P's rows stand for its columns.
    m, r = v.shape
    pvt, vpv, s_inv, kt, w_new, p_new = scratch
    inv_lam = 1.0 / forgetting
    p = P[i]
    _pv_and_vpv(p, v, pvt, vpv)
    nis = innovation_inverse(vpv, e, forgetting, s_inv) / noise_var[i]
    since_reset[i] += 1
    if reset_factor > 0.0 and math.isfinite(nis):
        if has_mean[i] and since_reset[i] > shots and nis > reset_factor * max(nis_mean[i], float(m)):
            p = p_prior[i]  # an abrupt change: start again from the prior covariance
            _pv_and_vpv(p, v, pvt, vpv)
            innovation_inverse(vpv, e, forgetting, s_inv)
            n_resets[i] += 1
            since_reset[i] = 0
        else:
            nis_mean[i] = 0.98 * nis_mean[i] + 0.02 * nis if has_mean[i] else nis
            has_mean[i] = True
    # K^T = S^-1 (P V^T)^T (m, r), w + K e, then P - K V P on the upper triangle, mirrored
    _product(s_inv, pvt, kt)
    check = 0.0  # x - x is NaN exactly when x is not finite: one test for the whole update
    for a in range(r):
        w_new[a] = W[i, a]
    for c in range(m):
        ec = e[c]
        for a in range(r):
            w_new[a] += kt[c, a] * ec
    for a in range(r):
        check += w_new[a] - w_new[a]
    trace = 0.0
    for a in range(r):
        for c in range(a, r):
            x = p[a, c]
            for j in range(m):
                x -= kt[j, a] * pvt[j, c]
            x *= inv_lam
            p_new[a, c] = x
            p_new[c, a] = x
            check += x - x
        trace += p_new[a, a]
    if trace > max_trace[i]:  # no wind-up when the excitation fades
        f = max_trace[i] / trace
        for a in range(r):
            for c in range(r):
                p_new[a, c] *= f
    if math.isfinite(check) and math.isfinite(trace):
        W[i, :] = w_new
        P[i, :, :] = p_new
        n_updates[i] += 1
