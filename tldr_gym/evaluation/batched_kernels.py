"""Numba kernels of :class:`~tldr_gym.evaluation.batched.BatchedTrackingController`: the tracking
terms before the control law and the PD fallback and torque limits after it, one pass over the
batch each, where NumPy would take a few dozen calls on (n, 2) arrays (about 1 us of overhead
each). The arithmetic is the per-episode controller's
(:meth:`~tldr_gym.controllers.tracking.TrackingController._act`), operation for operation."""

from __future__ import annotations

import math
from typing import Any

from numba import njit


@njit(cache=True, error_model="numpy")
def tracking_terms(
    obs: Any,
    n_dof: int,
    tracked: Any,
    half_dt: float,
    kp: Any,
    kd: Any,
    pd_kp: Any,
    pd_kd: Any,
    q: Any,
    pd: Any,
    v: Any,
) -> int:
    """From observations ``(cos q, sin q, q', q_ref, q'_ref, q''_ref)`` (n, obs_dim): the angles
    ``q`` (n, n_dof), the PD law's torques ``pd`` (n, k) and the commanded accelerations ``v``
    (n, k) of the ``tracked`` joints (k,). Returns the first sub-env whose observation is not
    finite (the outputs are then incomplete), or -1."""
    num, k = obs.shape[0], tracked.shape[0]
    n = n_dof
    for i in range(num):
        for j in range(obs.shape[1]):
            if not math.isfinite(obs[i, j]):
                return i
        for j in range(n):
            q[i, j] = math.atan2(obs[i, n + j], obs[i, j])
        for t in range(k):
            j = tracked[t]
            r, rv, ra = obs[i, 3 * n + t], obs[i, 3 * n + k + t], obs[i, 3 * n + 2 * k + t]
            err = (r - q[i, j] + math.pi) % (2 * math.pi) - math.pi
            derr = rv - half_dt * ra - obs[i, 2 * n + j]
            pd[i, t] = pd_kp[t] * err + pd_kd[t] * derr
            v[i, t] = ra + kd[t] * derr + kp[t] * err
    return -1


@njit(cache=True, error_model="numpy")
def fallback_and_clip(tau: Any, pd: Any, limits: Any, fallbacks: Any, out: Any) -> None:
    """``out`` (n, a): each row of the law's torques ``tau`` clipped to ``limits``, or the PD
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
