"""Filtered regression: learn ``y = V(x) w`` from noisy velocities without differentiating them.

A robot measures velocities with noise and no accelerations. Differentiating the velocities
(:class:`~tldr_gym.controllers.estimation.TransitionEstimator`'s Savitzky-Golay slope) amplifies
their noise into the acceleration inputs ``q''`` of the regression, and least squares on noisy
inputs is biased (errors in variables). The adaptive-control answer (torque filtering; Slotine
and Li's composite adaptation) is to pass both sides of the linear-in-parameters model through
the same stable low-pass filter ``F``:

.. math::
   F[y]_k = F[V(x) w]_k = F[V(x)]_k\\, w

which holds exactly for any linear filter, since ``w`` is constant. For a model affine in ``q''``
(rigid-body inverse dynamics: the true regressor, ``tldr-rb``'s blocks), ``V`` at the raw forward
difference ``q''_k = (q'_{k+1} - q'_k) / dt`` of the measured velocities is affine in their
noise, and ``F`` acts on the difference: ``F(z) (z - 1) / dt`` is a band-pass whose noise gain
for white velocity noise is about ``sqrt(dt lambda^3 / 4)`` (1.6/s at lambda = 10 rad/s, dt =
10 ms) against 16.9/s for the Savitzky-Golay slope of the default window. (Summation by parts
shows it is the momentum form ``M q'' = d/dt(M q') - dM/dt q'`` in discrete time: the
derivative moves onto the filter.)

``F`` here is the critically damped second-order low-pass ``((1 - a) / (1 - a z^-1))^2``, ``a =
exp(-lambda dt)``, unit gain at rest, started from zero (the identity above holds from the first
sample on). The filtered rows are correlated over about ``2 / lambda``; the fit treats them as
independent, as least squares on any filtered regression does.
"""

from __future__ import annotations

import math

import numpy as np

DEFAULT_FILTER_BANDWIDTH = 10.0
"""rad/s: twice the tracking loop's bandwidth, so the filter keeps the motion's content"""


class RegressionFilter:
    """The filter ``F`` of both sides of a linear regression, over ``n`` episodes.

    Parameters
    ----------
    bandwidth
        ``lambda`` (rad/s): the filter's corner frequency, in ``(0, pi / dt)``.
    dt
        The sample period (s) of the transitions fed to :meth:`step`.
    """

    def __init__(self, bandwidth: float = DEFAULT_FILTER_BANDWIDTH, dt: float = 0.01):
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt!r} is invalid; valid range is (0, inf) (s)")
        nyquist = math.pi / dt
        if not (isinstance(bandwidth, (int, float)) and 0 < bandwidth < nyquist):
            raise ValueError(
                f"filter bandwidth = {bandwidth!r} is invalid; valid range is (0, pi / dt = {nyquist!r}) rad/s"
            )
        self.bandwidth, self.dt = float(bandwidth), float(dt)
        self.pole = math.exp(-self.bandwidth * self.dt)
        self._gain = 1.0 - self.pole
        self._v: np.ndarray | None = None  # (2, n, m, r): both stages' states of V
        self._y: np.ndarray | None = None  # (2, n, m)
        self.n = 0

    def fresh(self) -> RegressionFilter:
        """A filter with these settings and no state."""
        return RegressionFilter(self.bandwidth, self.dt)

    def reset(self, n: int = 1) -> None:
        """Zero state for ``n`` episodes (allocated at the first :meth:`step`)."""
        self.n = int(n)
        self._v = self._y = None

    def step(self, rows: np.ndarray | None, v: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Feed one transition of the episodes ``rows`` (None: all ``n``, in order): ``V(x)`` (B, m, r)
        and ``y`` (B, m); return the filtered ``(F[V], F[y])`` of these episodes (new arrays). The
        same operations in the same order whatever the batch, so an episode filters alike alone
        and in a batch."""
        if self._v is None or self._y is None:
            self._v = np.zeros((2, self.n, *v.shape[1:]))
            self._y = np.zeros((2, self.n, *y.shape[1:]))
        a, g = self.pole, self._gain
        out = []
        for state, signal in ((self._v, v), (self._y, y)):
            if rows is None:
                state[0] = a * state[0] + g * signal
                state[1] = a * state[1] + g * state[0]
                out.append(state[1].copy())
            else:
                first = a * state[0, rows] + g * signal
                second = a * state[1, rows] + g * first
                state[0, rows], state[1, rows] = first, second
                out.append(second)
        return out[0], out[1]

    def noise_gain(self) -> float:
        """Std of ``F[(n_{k+1} - n_k) / dt]`` per unit std of white noise ``n`` (1/s): what the
        filtered acceleration input carries of the velocity noise (computed from the filter's
        impulse response)."""
        k = np.arange(int(40 / (self.bandwidth * self.dt)) + 2)
        h = self._gain**2 * (k + 1) * self.pole**k  # impulse response of F
        d = np.diff(np.concatenate([[0.0], h])) / self.dt  # of F (1 - z^-1) / dt
        return float(np.sqrt(np.sum(d**2)))


__all__ = ["DEFAULT_FILTER_BANDWIDTH", "RegressionFilter"]
