"""The Numba kernel of :meth:`TrackingVectorEnv.step <tldr_gym.envs.vector.TrackingVectorEnv.step>`:
after MuJoCo has stepped the batch, the divergence test, the tracking errors, rewards, model inputs
and observations of every sub-env in one pass (NumPy took about 30 calls on (n, 2) arrays). The
arithmetic is :meth:`TrackingEnv.step <tldr_gym.envs.tracking_env.TrackingEnv.step>`'s, operation for
operation on Python floats (``math.sin``, ``%``, left-to-right sums), so that the vector env
stays bit-identical to single envs."""

from __future__ import annotations

import math
from typing import Any

from numba import njit

from tldr_gym.compiled import notice_compilation

notice_compilation()  # a line on stderr when these kernels compile (Numba's cache is cold)


@njit(cache=True, error_model="numpy")
def task_step(
    x: Any,
    x0: Any,
    warned: Any,
    warnings: Any,
    select: Any,
    bounds: Any,
    ref: Any,
    tracked: Any,
    old_obs: Any,
    effort: Any,
    inv_dt: float,
    velocity_weight: float,
    effort_weight: float,
    plain: bool,
    diverged: Any,
    qacc: Any,
    err: Any,
    rewards: Any,
    model_input: Any,
    obs: Any,
) -> bool:
    """Fill ``diverged`` (num,), ``qacc`` (num, n), ``err`` (num, k) and ``rewards`` (num,) from
    the states before (``x0``) and after (``x``, (num, 2n): q, q') the step; a sub-env whose
    velocity or angle left ``bounds`` or whose MuJoCo instability counters (``warnings @ select``)
    grew past ``warned`` gets its state ``x0`` back and is marked diverged. With ``plain`` (no
    realistic sensing) also ``model_input`` (num, 4n: sin q, cos q, q', q'' from the last
    observation and the step) and the observation ``obs`` (num, 3n + 3k: cos q, sin q, q',
    reference). ``ref`` (num, 3k) is the reference at the new step, ``effort`` (num, a) the
    squared normalised torques. Returns whether every sub-env stayed finite."""
    num = x.shape[0]
    n, k = x.shape[1] // 2, tracked.shape[0]
    all_ok = True
    for i in range(num):
        w = 0
        for j in range(select.shape[0]):
            w += warnings[i, j] * select[j]
        ok = w == warned[i]
        for j in range(2 * n):
            ok = ok and abs(x[i, j]) < bounds[j]
        for j in range(n):  # the step's acceleration, a diverged one included (as TrackingEnv.step)
            qacc[i, j] = (x[i, n + j] - x0[i, n + j]) * inv_dt
        diverged[i] = not ok
        if not ok:  # keep the last finite state
            all_ok = False
            for j in range(2 * n):
                x[i, j] = x0[i, j]
        cost, vcost, ecost = 0.0, 0.0, 0.0
        for t in range(k):
            j = tracked[t]
            e = (x[i, j] - ref[i, t] + math.pi) % (2 * math.pi) - math.pi
            ve = x[i, n + j] - ref[i, k + t]
            err[i, t] = e
            cost += e * e
            vcost += ve * ve
        for j in range(effort.shape[1]):
            ecost += effort[i, j]
        rewards[i] = -(cost + velocity_weight * vcost + effort_weight * ecost)
        if plain:
            for j in range(n):
                model_input[i, j] = old_obs[i, n + j]
                model_input[i, n + j] = old_obs[i, j]
                model_input[i, 2 * n + j] = x0[i, n + j]
                model_input[i, 3 * n + j] = qacc[i, j]
                obs[i, j] = math.cos(x[i, j])
                obs[i, n + j] = math.sin(x[i, j])
                obs[i, 2 * n + j] = x[i, n + j]
            for j in range(3 * k):
                obs[i, 3 * n + j] = ref[i, j]
    return all_ok
