"""Per-episode tracking metrics: what the harness, the tuner and the RL validation score."""

from __future__ import annotations

import math

import numpy as np

#: the start-up transient: every episode starts 0.05 rad off the reference (s)
TRANSIENT_SECONDS = 2.0


def episode_metrics(
    errors: np.ndarray, torques: np.ndarray, shots: int, n_steps: int, dt: float = 0.01
) -> dict[str, float]:
    """Per-episode tracking metrics (rad; steps missing after a divergence count as an error of pi).

    ``rmse`` over the episode; ``rmse_after_adaptation`` after the first ``shots`` steps;
    ``transient_rmse`` over the first :data:`TRANSIENT_SECONDS`; ``steady_rmse`` over the second
    half of the episode (where the model's own error shows, not the shared start-up transient);
    ``max_error``, the largest absolute error of any tracked joint after the transient; ``effort``,
    the RMS applied torque (N m).
    """
    e = np.asarray(errors, dtype=np.float64).reshape(len(errors), -1)
    if len(e) < n_steps:
        pad = np.full((n_steps - len(e), e.shape[1] if e.size else 1), math.pi)
        e = np.concatenate([e, pad]) if e.size else pad
    sq = np.sum(e**2, axis=1) / e.shape[1]  # mean over tracked joints
    after = sq[shots:] if shots < len(sq) else sq[-1:]
    transient = max(1, min(len(sq) - 1, round(TRANSIENT_SECONDS / dt)))
    t = np.asarray(torques, dtype=np.float64)
    return {
        "rmse": float(np.sqrt(np.mean(sq))),
        "rmse_after_adaptation": float(np.sqrt(np.mean(after))),
        "transient_rmse": float(np.sqrt(np.mean(sq[:transient]))),
        "steady_rmse": float(np.sqrt(np.mean(sq[len(sq) // 2 :]))),
        "max_error": float(np.max(np.abs(e[transient:]))),
        "effort": float(np.sqrt(np.mean(t**2))) if t.size else 0.0,
    }
