"""The Numba kernel of :meth:`TrackingVectorEnv.step <tldr_gym.envs.vector.TrackingVectorEnv.step>`:
after MuJoCo has stepped the batch, the divergence test, the tracking errors, rewards, model inputs
and observations of every sub-env in one pass (NumPy took about 30 calls on (n, 2) arrays). The
divergence test and the reward are :mod:`tldr_gym.envs.step_core`'s, the functions
:meth:`TrackingEnv.step <tldr_gym.envs.tracking_env.TrackingEnv.step>` runs on Python floats,
compiled here: one source, the same operations (``math.sin``, ``%``, left-to-right sums), so the
vector env stays bit-identical to single envs."""

from __future__ import annotations

import hashlib
import inspect
import math
import warnings
from typing import Any

from numba import njit

from tldr_gym.compiled import notice_compilation
from tldr_gym.envs import step_core

notice_compilation()  # a line on stderr when these kernels compile (Numba's cache is cold)

#: the hash of :mod:`~tldr_gym.envs.step_core`'s source (its functions and reward weights) that the
#: kernel's cached code was compiled from. Numba keys its cache on this file only: when step_core
#: changes, this hash must change too (which recompiles); until then the kernel compiles afresh in
#: every process instead of reading a stale cache.
STEP_CORE_HASH = "5a15c0ad45351bc0"
_step_core_hash: str | None
try:
    _step_core_hash = hashlib.sha256(inspect.getsource(step_core).encode()).hexdigest()[:16]
except OSError:  # no source to hash (nor for Numba's cache to key on)
    _step_core_hash = None
_CACHE = _step_core_hash == STEP_CORE_HASH
if _step_core_hash is not None and not _CACHE:
    warnings.warn(
        f"tldr_gym.envs.step_core changed: set STEP_CORE_HASH = {_step_core_hash!r} in {__file__} (until "
        "then the vector env's kernel compiles in every process)",
        stacklevel=1,
    )

_check_step = njit(inline="always", error_model="numpy")(step_core.check_step)
_tracking_reward = njit(inline="always", error_model="numpy")(step_core.tracking_reward)


@njit(cache=_CACHE, error_model="numpy")
def task_step(
    x: Any,
    x0: Any,
    warned: Any,
    warnings: Any,
    select: Any,
    speed_bound: float,
    ref: Any,
    tracked: Any,
    old_obs: Any,
    effort: Any,
    inv_dt: float,
    plain: bool,
    diverged: Any,
    qacc: Any,
    err: Any,
    rewards: Any,
    model_input: Any,
    obs: Any,
) -> bool:
    """Fill ``diverged`` (num,), ``qacc`` (num, n), ``err`` (num, k) and ``rewards`` (num,) from
    the states before (``x0``) and after (``x``, (num, 2n): q, q') the step; a sub-env that
    diverged (:func:`~tldr_gym.envs.step_core.check_step`; its MuJoCo instability counters are
    ``warnings @ select``, ``warned`` before the step) gets its state ``x0`` back. With ``plain``
    (no realistic sensing) also ``model_input`` (num, 4n: sin q, cos q, q', q'' from the last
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
        bad = _check_step(x[i, :n], x[i, n:], x0[i, n:], w != warned[i], speed_bound, inv_dt, qacc[i])
        diverged[i] = bad
        if bad:  # keep the last finite state
            all_ok = False
            for j in range(2 * n):
                x[i, j] = x0[i, j]
        rewards[i] = _tracking_reward(x[i, :n], x[i, n:], ref[i, :k], ref[i, k : 2 * k], tracked, effort[i], err[i])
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
