"""TLDR's adaptation: Bayesian linear regression on the learned features.

The prior is a Gaussian fitted to the training tasks' weights; the posterior given a support set
is closed form, ``Sigma^-1 = Sigma_0^-1 + V^T V / s^2`` and ``w = Sigma (Sigma_0^-1 w_0 + V^T t / s^2)``.
"""

from __future__ import annotations

import numpy as np


def prior_moments(train_weights: np.ndarray, rank: int, prior_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean (r,) and covariance (r, r) of the Gaussian fitted to the training weights (T, r).

    No training weights give N(0, I). A small ridge keeps the directions the tasks never moved
    in open; ``prior_scale`` multiplies the covariance.
    """
    W = train_weights
    r = rank
    if W.shape[0] == 0:
        return np.zeros(r), np.eye(r)
    mu = W.mean(axis=0)
    cov = np.atleast_2d(np.cov(W.T, bias=True)) if W.shape[0] > 1 else np.zeros((r, r))
    scale = float(np.mean(W**2)) or 1.0
    cov = cov + 1e-4 * scale * np.eye(r)
    return mu, prior_scale * cov


def posterior(
    mu: np.ndarray, cov: np.ndarray, V: np.ndarray, t: np.ndarray, noise_var: float
) -> tuple[np.ndarray, np.ndarray]:
    """Posterior mean (r,) and covariance (r, r) of ``w`` given ``t = V w + noise``.

    ``V`` (n, r) and ``t`` (n,) stack every support equation; ``noise_var`` is the noise variance.
    """
    r = mu.shape[0]
    prior_prec = np.linalg.inv(cov)
    prec = prior_prec + V.T @ V / noise_var
    prec = 0.5 * (prec + prec.T)
    rhs = prior_prec @ mu + V.T @ t / noise_var
    L = np.linalg.cholesky(prec)
    w = np.linalg.solve(L.T, np.linalg.solve(L, rhs))
    Linv = np.linalg.solve(L, np.eye(r))
    return w, Linv.T @ Linv
