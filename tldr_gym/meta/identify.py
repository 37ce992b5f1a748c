"""Physical identification from a trained task-linear model (the paper's Section 4).

If the learned model is exact, ``V(x) w_t = V*(x) w*_t`` on every task, and with enough tasks
the learned representation equals the true one up to an invertible linear map ``P``:
``w*_t = P w_t`` and ``V*(x) = V(x) P^-1``. Given ``s >= r`` training tasks with known ``w*``,
``P`` is the least-squares solution of ``W_s P^T = W*_s``; then the estimated features are
``V(x) P^-1``, a new task's physical weights are ``P w`` with ``w`` adapted from its shots, and
where the weights are physical parameters themselves (the pendulum's inertia, ``m g l_c`` and
damping; the two-link chains' base parameters) they are read off by name.

Which tasks are known: ``known_tasks="r"`` (the paper's setting, s = r), ``"all"`` or a count
``s``; the ``s`` tasks are drawn without replacement from ``np.random.default_rng(seed)``
(:func:`choose_known_tasks`), "all" takes every one. Fewer than r is refused.

A learned representation wider than the true one (``k > r`` features, as the benchmark's models
of the two-link chains, k = 2r) is first reduced to its ``r`` principal directions
(:func:`reduce_representation`: the leading singular directions of the training tasks'
predictions, the same whitened SVD TLDR's ``rank="auto"`` truncation uses; no true weight is
involved), so that ``P`` is square and ``s = r`` tasks determine it. ``reduce=False`` keeps the
``k`` learned features instead: ``P`` is then ``(r, k)``, needs ``s >= k`` known tasks, and the
estimated features are ``V(x) P^+``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np

from tldr_gym.meta.base import TaskData
from tldr_gym.physics import TaskLinearSystem

#: what an identify run writes (``tldr-gym identify``, on a system or an env)
IDENTIFY_FILES = ("identification.json", "identification.csv", "identification.png")

KNOWN_TASK_NAMES = ("r", "all")
"""the named choices of ``known_tasks`` besides a count"""


@dataclass(frozen=True)
class Identification:
    """The linear map from learned to true weights and what it implies."""

    P: np.ndarray
    """(r, q) map with w* ~= P c, c the (reduced, q = r) or learned (q = k) weights"""
    estimated_weights: np.ndarray
    """(T, r) every training task's weights mapped to physical ones"""
    feature_error: float
    """relative L2 error of the estimated features ``V(x) P^-1`` against V*(x) over the evaluation inputs"""
    parameter_error: float
    """relative Frobenius error of the estimated against the true weights on all T training tasks"""
    condition_number: float
    """condition number of P"""
    known: tuple[int, ...] = ()
    """indices of the s training tasks whose true weights fitted P"""
    parameter_error_known: float = 0.0
    """the same over the s known tasks only (0 up to round-off when s = r: P interpolates them)"""
    parameter_error_unknown: float | None = None
    """the same over the T - s training tasks not used to fit P (None when s = T)"""
    weight_map: np.ndarray | None = None
    """(k, r) learned weights to reduced ones, ``c = weight_map^T w`` (None: no reduction)"""
    feature_map: np.ndarray | None = None
    """(k, r) learned features to reduced ones, ``V_r(x) = V(x) feature_map`` (None: no reduction)"""
    feature_error_per_feature: tuple[float, ...] = ()
    """the feature error of each estimated true feature (column) separately"""

    @property
    def n_known(self) -> int:
        """s, the number of known tasks"""
        return len(self.known)

    def physical_weights(self, w: np.ndarray) -> np.ndarray:
        """A task's physical weights ``P c`` from its learned weights ``w`` (k,)."""
        c = np.asarray(w, np.float64)
        if self.weight_map is not None:
            c = self.weight_map.T @ c
        return self.P @ c

    def features(self, learned_features: np.ndarray) -> np.ndarray:
        """The estimated true features ``V_r(x) P^-1`` from the learned ``V(x)`` (..., m, k)."""
        V = np.asarray(learned_features, np.float64)
        if self.feature_map is not None:
            V = V @ self.feature_map
        return V @ np.linalg.pinv(self.P)


def fit_linear_map(learned: np.ndarray, true: np.ndarray) -> np.ndarray:
    """``P`` (r*, r) minimising ``|W P^T - W*|``, for ``W`` (s, r) and ``W*`` (s, r*), ``s >= r``."""
    learned, true = np.asarray(learned, np.float64), np.asarray(true, np.float64)
    if learned.ndim != 2 or true.ndim != 2 or learned.shape[0] != true.shape[0]:
        raise ValueError(f"need learned (s, r) and true (s, r*) weights, got {learned.shape} and {true.shape}")
    s, r = learned.shape
    if s < r:
        raise ValueError(f"identification needs s >= r known tasks: at least {r}, got s = {s}")
    P_T, *_ = np.linalg.lstsq(learned, true, rcond=None)
    return P_T.T


def relative_error(estimate: np.ndarray, truth: np.ndarray) -> float:
    return float(np.linalg.norm(np.asarray(estimate) - truth) / cast(float, max(np.linalg.norm(truth), 1e-300)))


def known_task_count(known_tasks: int | str, n_tasks: int, rank: int) -> int:
    """``s`` for ``known_tasks`` (``"r"``, ``"all"`` or a count) among ``n_tasks`` training tasks
    of a system with ``rank`` true weights; ``ValueError`` naming the number needed otherwise."""
    if isinstance(known_tasks, str):
        if known_tasks == "r":
            s = rank
        elif known_tasks == "all":
            s = n_tasks
        elif known_tasks.isdigit():
            s = int(known_tasks)
        else:
            raise ValueError(
                f"known_tasks = {known_tasks!r} is invalid; valid values are 'r', 'all' or a count "
                f"in [r = {rank}, {n_tasks}]"
            )
    elif isinstance(known_tasks, (int, np.integer)) and not isinstance(known_tasks, bool):
        s = int(known_tasks)
    else:
        raise ValueError(
            f"known_tasks = {known_tasks!r} is invalid; valid values are 'r', 'all' or a count "
            f"in [r = {rank}, {n_tasks}]"
        )
    if s < rank:
        raise ValueError(
            f"identification needs at least r = {rank} known tasks (one per true weight), got known_tasks = {s}"
        )
    if s > n_tasks:
        raise ValueError(f"known_tasks = {s} exceeds the {n_tasks} training tasks; valid range is [{rank}, {n_tasks}]")
    return s


def choose_known_tasks(n_tasks: int, rank: int, known_tasks: int | str = "r", seed: int = 0) -> np.ndarray:
    """The sorted indices of the ``s`` known training tasks: all of them for ``"all"`` (or
    ``s = n_tasks``), else ``s`` drawn without replacement from ``np.random.default_rng(seed)``."""
    s = known_task_count(known_tasks, n_tasks, rank)
    if s == n_tasks:
        return np.arange(n_tasks)
    return np.sort(np.random.default_rng(seed).choice(n_tasks, size=s, replace=False))


def reduce_representation(V: np.ndarray, W: np.ndarray, rank: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``rank`` principal directions of a learned representation: ``(feature_map, weight_map)``,
    both (k, rank), with ``V_r = V feature_map`` and ``c = weight_map^T w``, so that ``V_r c`` is
    the best rank-``rank`` approximation of the training predictions ``V w_t``.

    ``V`` (N, m, k) holds the learned features on the training inputs, ``W`` (T, k) the training
    weights. With ``L L^T`` the features' Gram matrix and ``W L = U S Q^T``:
    ``feature_map = L^-T Q_r`` and ``weight_map = L Q_r`` (TLDR's own rank truncation, the singular
    values of the predictions, unchanged when a feature and its weight are rescaled inversely).
    """
    V = np.asarray(V, np.float64)
    W = np.asarray(W, np.float64)
    k = W.shape[1]
    if not (1 <= rank <= k):
        raise ValueError(f"rank = {rank} is invalid for {k} learned features; valid range is [1, {k}]")
    Vm = V.reshape(-1, k)
    G = Vm.T @ Vm / max(Vm.shape[0], 1)
    G = G + 1e-12 * np.trace(G) * np.eye(k)
    L = np.linalg.cholesky(G)
    _, _, Qt = np.linalg.svd(W @ L, full_matrices=False)
    Q = Qt[:rank].T
    return np.linalg.solve(L.T, Q), L @ Q


def identify(
    learner,
    system: TaskLinearSystem,
    tasks: Sequence[TaskData],
    x_eval: np.ndarray,
    known_tasks: int | str = "r",
    seed: int = 0,
    reduce: bool = True,
    x_train: np.ndarray | None = None,
) -> Identification:
    """Identify ``P`` from ``known_tasks`` training tasks' true weights (see the module docstring).

    ``learner`` is a trained task-linear model whose ``train_weights`` row t belongs to
    ``tasks[t]``; the feature error is measured on ``x_eval``; ``x_train`` (default ``x_eval``)
    are the inputs the reduction of a wider representation is computed on (the training inputs).
    """
    W = np.asarray(learner.train_weights, np.float64)
    if W.ndim != 2 or W.shape[0] != len(tasks):
        raise ValueError(f"the learner holds {W.shape[0]} training weights, got {len(tasks)} tasks")
    if any(t.true_weights is None for t in tasks):
        raise ValueError("identification needs the true weights of the known tasks")
    W_star = np.stack([cast(np.ndarray, t.true_weights) for t in tasks])  # none is None (checked above)
    r, k = system.rank, W.shape[1]
    if W_star.shape[1] != r:
        raise ValueError(f"the tasks' true weights have {W_star.shape[1]} entries, the system's r = {r}")
    if k < r:
        raise ValueError(f"the learned rank {k} is below the system's r = {r}: P cannot be invertible")
    known = choose_known_tasks(len(tasks), r, known_tasks, seed)
    feature_map = weight_map = None
    C = W
    if k > r and reduce:
        feature_map, weight_map = reduce_representation(learner.features(x_eval if x_train is None else x_train), W, r)
        C = W @ weight_map
    elif k > r and len(known) < k:
        raise ValueError(
            f"without reduction the {k} learned features need at least {k} known tasks, got {len(known)}; "
            "reduce to r, or give more known tasks"
        )
    P = fit_linear_map(C[known], W_star[known])
    estimated = C @ P.T
    ident = Identification(
        P=P,
        estimated_weights=estimated,
        feature_error=0.0,
        parameter_error=relative_error(estimated, W_star),
        condition_number=float(np.linalg.cond(P)),
        known=tuple(int(i) for i in known),
        parameter_error_known=relative_error(estimated[known], W_star[known]),
        parameter_error_unknown=None,
        weight_map=weight_map,
        feature_map=feature_map,
    )
    V_true = system.features(x_eval)
    V_est = ident.features(learner.features(x_eval))
    unknown = np.setdiff1d(np.arange(len(tasks)), known)
    return Identification(
        **{
            **ident.__dict__,
            "feature_error": relative_error(V_est, V_true),
            "feature_error_per_feature": tuple(relative_error(V_est[..., j], V_true[..., j]) for j in range(r)),
            "parameter_error_unknown": relative_error(estimated[unknown], W_star[unknown]) if unknown.size else None,
        }
    )


def identify_task(learner, ident: Identification | np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A new task's physical weights ``P w`` with ``w`` adapted from its shots ``(x, y)``
    (``ident``: an :class:`Identification`, or a square ``P`` for an unreduced model)."""
    w = np.asarray(learner.adapt(x, y).weights, np.float64)
    if isinstance(ident, Identification):
        return ident.physical_weights(w)
    return np.asarray(ident, np.float64) @ w


def physical_parameters(system: TaskLinearSystem, weights: np.ndarray) -> dict[str, float]:
    """Name the identified weights; for every system here they are the identifiable physical
    combinations (pendulum: ``inertia_pivot = I_com + m l_c^2``, ``m_g_com = m g l_c``,
    ``damping = b``; dipole: ``U``, ``p``; two-link: the base parameters ``th1..th5``, ``b1, b2``),
    plus what follows from them: the pendulum's ``mass_times_com = m l_c``, and on a chain whose
    weights hold ``th3 = m2 l1 lc2`` and ``th5 = m2 lc2`` the first link's length ``length1 = th3 / th5``."""
    w = np.asarray(weights, np.float64)
    if w.shape != (system.rank,):
        raise ValueError(f"weights must have shape ({system.rank},), got {w.shape}")
    out = dict(zip(system.weight_names, map(float, w)))
    if system.name == "pendulum":
        gravity = getattr(system, "gravity", 9.81)
        out["mass_times_com"] = out["m_g_com"] / gravity
    if "th3" in out and "th5" in out:
        out["length1"] = out["th3"] / out["th5"] if out["th5"] != 0 else float("nan")
    return out
