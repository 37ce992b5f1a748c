"""Physical identification from a trained TLDR model (the paper's Section 4).

If the learned model is exact, ``V(x) w_t = V*(x) w*_t`` on every task, and with enough tasks
the learned representation equals the true one up to an invertible linear map ``P``:
``w*_t = P w_t`` and ``V*(x) = V(x) P^-1``. Given ``s >= r`` training tasks with known ``w*``,
``P`` is the least-squares solution of ``W P^T = W*``; then the estimated features are
``V(x) P^-1``, a new task's physical weights are ``P w`` with ``w`` adapted from its shots, and
where the weights are physical parameters themselves (the pendulum's inertia, ``m g l_c`` and
damping) they are read off by name.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np

from tldr_gym.meta.base import TaskData
from tldr_gym.physics import TaskLinearSystem


@dataclass(frozen=True)
class Identification:
    """The linear map from learned to true weights and what it implies."""

    P: np.ndarray
    """(r, r) map with w* ~= P w"""
    estimated_weights: np.ndarray
    """(s, r) the training tasks' weights mapped to physical ones, W P^T"""
    feature_error: float
    """relative L2 error of V(x) P^-1 against V*(x) over the evaluation inputs"""
    parameter_error: float
    """relative Frobenius error of W P^T against W* on the s training tasks"""
    condition_number: float
    """condition number of P"""


def fit_linear_map(learned: np.ndarray, true: np.ndarray) -> np.ndarray:
    """``P`` (r*, r) minimising ``|W P^T - W*|``, for ``W`` (s, r) and ``W*`` (s, r*), ``s >= r``."""
    learned, true = np.asarray(learned, np.float64), np.asarray(true, np.float64)
    if learned.ndim != 2 or true.ndim != 2 or learned.shape[0] != true.shape[0]:
        raise ValueError(f"need learned (s, r) and true (s, r*) weights, got {learned.shape} and {true.shape}")
    s, r = learned.shape
    if s < r:
        raise ValueError(f"identification needs s >= r known tasks, got s = {s} for r = {r}")
    P_T, *_ = np.linalg.lstsq(learned, true, rcond=None)
    return P_T.T


def relative_error(estimate: np.ndarray, truth: np.ndarray) -> float:
    return float(np.linalg.norm(np.asarray(estimate) - truth) / cast(float, max(np.linalg.norm(truth), 1e-300)))


def identify(
    learner, system: TaskLinearSystem, tasks: Sequence[TaskData], x_eval: np.ndarray, n_known: int | None = None
) -> Identification:
    """Identify ``P`` from the first ``n_known`` (default all) training tasks' true weights.

    ``learner`` is a trained TLDR model whose ``train_weights`` row t belongs to ``tasks[t]``.
    """
    W = np.asarray(learner.train_weights, np.float64)
    if W.shape[0] != len(tasks):
        raise ValueError(f"the learner holds {W.shape[0]} training weights, got {len(tasks)} tasks")
    if any(t.true_weights is None for t in tasks):
        raise ValueError("identification needs the true weights of the known tasks")
    W_star = np.stack([cast(np.ndarray, t.true_weights) for t in tasks])  # none is None (checked above)
    s = len(tasks) if n_known is None else int(n_known)
    if not (1 <= s <= len(tasks)):
        raise ValueError(f"n_known = {n_known!r} is invalid; valid range is [1, {len(tasks)}]")
    if learner.rank != system.rank:
        raise ValueError(f"the learned rank {learner.rank} differs from the system's r = {system.rank}")
    P = fit_linear_map(W[:s], W_star[:s])
    V_true = system.features(x_eval)
    V_est = learner.features(x_eval) @ np.linalg.pinv(P)
    return Identification(
        P=P,
        estimated_weights=W[:s] @ P.T,
        feature_error=relative_error(V_est, V_true),
        parameter_error=relative_error(W[:s] @ P.T, W_star[:s]),
        condition_number=float(np.linalg.cond(P)),
    )


def identify_task(learner, P: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A new task's physical weights ``P w`` with ``w`` adapted from its shots ``(x, y)``."""
    return P @ learner.adapt(x, y).weights


def physical_parameters(system: TaskLinearSystem, weights: np.ndarray) -> dict[str, float]:
    """Name the identified weights; for every system here they are the identifiable physical
    combinations (pendulum: ``inertia_pivot = I_com + m l_c^2``, ``m_g_com = m g l_c``,
    ``damping = b``; dipole: ``U``, ``p``; two-link: the base parameters ``th1..th5``, ``b1, b2``)."""
    w = np.asarray(weights, np.float64)
    if w.shape != (system.rank,):
        raise ValueError(f"weights must have shape ({system.rank},), got {w.shape}")
    out = dict(zip(system.weight_names, map(float, w)))
    if system.name == "pendulum":
        gravity = getattr(system, "gravity", 9.81)
        out["mass_times_com"] = out["m_g_com"] / gravity
    return out
