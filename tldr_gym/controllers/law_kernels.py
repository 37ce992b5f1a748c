"""Numba kernels of the tracking controllers: the tracking terms before the control law, and the
PD fallback and torque limits after it, one pass over a batch of episodes each (a single episode is
a batch of one). NumPy would take a few dozen calls on (n, 2) arrays, about 1 us of overhead each;
the per-episode and the batched controllers share these, so they do the same arithmetic."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from tldr_gym.compiled import notice_compilation

notice_compilation()  # a line on stderr when these kernels compile (Numba's cache is cold)


def kernel_gains(*gains: Any) -> tuple[np.ndarray, ...]:
    """Gain vectors as the kernels take them: contiguous float64 (k,)."""
    return tuple(np.ascontiguousarray(g, dtype=np.float64).reshape(-1) for g in gains)


def commands(
    obs: np.ndarray, q: np.ndarray, tracked: np.ndarray, half_dt: float, gains: tuple[np.ndarray, ...]
) -> tuple[np.ndarray, np.ndarray, int]:
    """:func:`tracking_terms` with its outputs allocated: ``pd``, ``v`` and the first row that is
    not finite (-1: none); ``gains`` are ``kp, kd, pd_kp, pd_kd`` from :func:`kernel_gains`."""
    num, k = obs.shape[0], tracked.shape[0]
    pd, v = np.empty((num, k)), np.empty((num, k))
    kp, kd, pd_kp, pd_kd = gains
    return pd, v, tracking_terms(obs, q, tracked, half_dt, kp, kd, pd_kp, pd_kd, pd, v)


def model_inputs(q: np.ndarray, qd: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The inverse-dynamics model's inputs ``(sin q, cos q, q', v)`` (N, 3 n_dof + k) from angles
    ``q`` and velocities ``qd`` (N, n_dof) and accelerations ``v`` (N, k)."""
    out = np.empty((q.shape[0], 3 * q.shape[1] + v.shape[1]))
    _model_inputs(q, qd, v, out)
    return out


def limited(tau: np.ndarray, pd: np.ndarray, limits: np.ndarray, fallbacks: np.ndarray) -> np.ndarray:
    """:func:`fallback_and_clip` into a fresh (N, a) array of torques."""
    out = np.empty((pd.shape[0], limits.shape[0]))
    fallback_and_clip(np.ascontiguousarray(tau, dtype=np.float64), pd, limits, fallbacks, out)
    return out


@njit(cache=True, error_model="numpy")
def tracking_terms(
    obs: Any,
    q: Any,
    tracked: Any,
    half_dt: float,
    kp: Any,
    kd: Any,
    pd_kp: Any,
    pd_kd: Any,
    pd: Any,
    v: Any,
) -> int:
    """The PD law's torques ``pd`` (N, k) and the commanded accelerations ``v`` (N, k) of the
    ``tracked`` joints (k,), from observations ``(cos q, sin q, q', q_ref, q'_ref, q''_ref)``
    (N, obs_dim) and their angles ``q`` (N, n_dof). Returns the first row whose observation or
    angle is not finite (the outputs are then incomplete), or -1.

    The velocity reference is taken ``half_dt`` back (``q'_ref - dt/2 q''_ref``: semi-implicit
    Euler advances q with the end-of-step velocity, so the sampled loop then follows ``q_ref`` to
    ``O(dt^3)`` per step)."""
    num, n, k = obs.shape[0], q.shape[1], tracked.shape[0]
    for i in range(num):
        for j in range(obs.shape[1]):
            if not math.isfinite(obs[i, j]):
                return i
        for j in range(n):
            if not math.isfinite(q[i, j]):
                return i
        for t in range(k):
            j = tracked[t]
            r, rv, ra = obs[i, 3 * n + t], obs[i, 3 * n + k + t], obs[i, 3 * n + 2 * k + t]
            err = (r - q[i, j] + math.pi) % (2 * math.pi) - math.pi
            derr = rv - half_dt * ra - obs[i, 2 * n + j]
            pd[i, t] = pd_kp[t] * err + pd_kd[t] * derr
            v[i, t] = ra + kd[t] * derr + kp[t] * err
    return -1


@njit(cache=True, error_model="numpy")
def _model_inputs(q: Any, qd: Any, v: Any, out: Any) -> None:
    num, n = q.shape
    for i in range(num):
        for j in range(n):
            out[i, j] = math.sin(q[i, j])
            out[i, n + j] = math.cos(q[i, j])
            out[i, 2 * n + j] = qd[i, j]
        for j in range(v.shape[1]):
            out[i, 3 * n + j] = v[i, j]


@njit(cache=True, error_model="numpy")
def fallback_and_clip(tau: Any, pd: Any, limits: Any, fallbacks: Any, out: Any) -> None:
    """``out`` (N, a): each row of the law's torques ``tau`` clipped to ``limits``, or the PD
    law's row ``pd`` where ``tau``'s is not finite (counted in ``fallbacks``)."""
    num, a = tau.shape
    for i in range(num):
        finite = True
        for j in range(a):
            finite = finite and math.isfinite(tau[i, j])
        src = tau if finite else pd
        if not finite:
            fallbacks[i] += 1
        for j in range(a):
            out[i, j] = min(max(src[i, j], -limits[j]), limits[j])


@njit(cache=True, error_model="numpy")
def accumulate_score(pred: Any, y: Any, mask: Any, sq_error: Any, sq_torque: Any) -> None:
    """The closed-loop score's sums: for each row in ``mask`` (N,), add ``|pred - y|^2`` to
    ``sq_error`` and ``|y|^2`` to ``sq_torque`` (a prediction that is not finite makes its
    episode's score NaN: the torque error is then unknown)."""
    num, m = y.shape
    for i in range(num):
        if not mask[i]:
            continue
        e, t = 0.0, 0.0
        for j in range(m):
            d = pred[i, j] - y[i, j]
            e += d * d
            t += y[i, j] * y[i, j]
        sq_error[i] += e
        sq_torque[i] += t
