"""A causal estimate of joint accelerations from measured velocities.

A robot measures ``q'`` (with noise), not ``q''``; an adaptive controller that regresses torques on
``(q, q', q'')`` must estimate ``q''`` from the velocity samples it has seen, and only those.
:class:`CausalDifferentiator` is a one-sided Savitzky-Golay filter: at every step it fits a
polynomial of degree ``order`` to the last ``window`` velocity samples (least squares) and returns
the fit's slope at the newest sample. That is a fixed FIR filter ``q''_t = sum_k h_k q'_{t-k}``
(:attr:`CausalDifferentiator.coefficients`):

* exact (no bias, no delay) when ``q'`` is a polynomial of degree <= ``order`` over the window:
  a constant acceleration with ``order >= 1``, an acceleration ramp with ``order >= 2``;
* on a sinusoid of frequency ``f`` it lags by :meth:`~CausalDifferentiator.delay` seconds and
  scales by :meth:`~CausalDifferentiator.gain`: ``order = 1`` lags by about ``(window - 1) dt / 2``
  (the window's centre), ``order = 2`` by about zero at low frequencies;
* white velocity noise of std ``s`` comes out as noise of std ``s * noise_gain``
  (:attr:`~CausalDifferentiator.noise_gain` = ``||h||_2``, in 1/s).

A wider window lowers the noise and, with ``order = 1``, raises the delay; a higher order removes
the delay at the cost of noise. ``window=2, order=1`` is the plain backward difference
``(q'_t - q'_{t-1}) / dt`` (noise gain ``sqrt(2) / dt``). The first ``window - 1`` estimates after a
reset use the samples there are (the fit's degree capped at their number minus one; 0 from a
single sample).

Which time an estimate describes: the estimate after the sample at step ``t`` is ``q''`` at
``t``. The envs' label ``info["qacc"] = (q'_{t+1} - q'_t) / dt`` of the transition from step ``t``
is the slope between two samples: ``window=2, order=1`` after the sample at ``t + 1`` reproduces it
exactly from noise-free velocities, and pairs with the state and torque of step ``t``.
The defaults (``window=10, order=2``) lag by 0.26 ms at 0.5 Hz and 1 ms at 1 Hz, scale by 1.0075
and 1.03 there, and have a noise gain of 40.7/s (0.41 rad/s^2 from the realistic sensing's 0.01
rad/s velocity noise).

It runs on one episode (samples of shape ``(n,)``) or a batch (``(N, n)``, any leading axes),
each row with its own history: :meth:`~CausalDifferentiator.reset` restarts all rows or those of
a mask.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

DEFAULT_WINDOW = 10
DEFAULT_ORDER = 2


def savitzky_golay_slope(n_samples: int, order: int, dt: float) -> np.ndarray:
    """Coefficients ``h`` (oldest sample first, shape ``(n_samples,)``) of the least-squares slope at
    the newest of ``n_samples`` samples ``dt`` apart, the fit of degree ``min(order, n_samples - 1)``."""
    degree = min(order, n_samples - 1)
    if degree < 1:
        return np.zeros(n_samples)
    ages = np.arange(n_samples - 1, -1, -1, dtype=np.float64)  # oldest first; the newest is at 0
    basis = np.vander(-ages, degree + 1, increasing=True)  # columns 1, t, t^2, ... in steps, t = 0 now
    # the fit's coefficients are pinv(basis) @ samples; its slope at t = 0 is the coefficient of t
    return np.linalg.pinv(basis)[1] / dt


class CausalDifferentiator:
    """Estimate ``q''`` from measured ``q'`` one sample at a time (see the module's docstring).

    Parameters
    ----------
    dt : float
        The sample period (s), > 0 (the env's ``dt``, 0.01).
    window : int
        Samples in each fit, >= 2.
    order : int
        Degree of the fitted polynomial, in ``[1, window - 1]``.

    Examples
    --------
    >>> diff = CausalDifferentiator(0.01)
    >>> for t in range(20):
    ...     qdd = diff.update(np.array([0.5 * t * 0.01]))  # q' a ramp: q'' = 0.5
    >>> round(float(qdd[0]), 12)
    0.5
    """

    def __init__(self, dt: float, window: int = DEFAULT_WINDOW, order: int = DEFAULT_ORDER):
        if isinstance(dt, (bool, np.bool_)) or not isinstance(dt, (int, float, np.integer, np.floating)):
            raise ValueError(f"dt = {dt!r} is invalid; it must be a real number, valid range is (0, inf) (s)")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt!r} is invalid; valid range is (0, inf) (s)")
        if isinstance(window, (bool, np.bool_)) or not isinstance(window, (int, np.integer)) or window < 2:
            raise ValueError(f"window = {window!r} is invalid; it must be an integer, valid range is [2, inf)")
        if isinstance(order, (bool, np.bool_)) or not isinstance(order, (int, np.integer)) or not 1 <= order < window:
            raise ValueError(
                f"order = {order!r} is invalid; it must be an integer, valid range is "
                f"[1, window - 1] = [1, {window - 1}]"
            )
        self.dt, self.window, self.order = float(dt), int(window), int(order)
        # row c: the coefficients after c samples, over the whole buffer (zeros for the missing older ones)
        self._table = np.zeros((self.window + 1, self.window))
        for count in range(1, self.window + 1):
            self._table[count, self.window - count :] = savitzky_golay_slope(count, self.order, self.dt)
        self._buffer: np.ndarray | None = None
        self._counts: np.ndarray | None = None

    @property
    def coefficients(self) -> np.ndarray:
        """The FIR filter of a full window, ``h_k`` for the sample ``k`` steps old (newest first)."""
        return self._table[self.window, ::-1].copy()

    @property
    def noise_gain(self) -> float:
        """Std of the estimate per unit std of white noise on the velocity samples (1/s): ``||h||_2``."""
        return float(np.linalg.norm(self._table[self.window]))

    def response(self, frequency: Any) -> np.ndarray:
        """The filter's complex response to ``q' = exp(i 2 pi f t)`` over the exact derivative's
        (1 for a perfect differentiator), at ``frequency`` (Hz, > 0)."""
        omega = 2 * np.pi * np.asarray(frequency, dtype=np.float64)
        ages = np.arange(self.window)
        h = self.coefficients
        filtered = np.sum(h * np.exp(-1j * omega[..., None] * ages * self.dt), axis=-1)
        return filtered / (1j * omega)

    def delay(self, frequency: Any) -> np.ndarray:
        """How far (s) the estimate lags the true ``q''`` on a sinusoid of ``frequency`` (Hz)."""
        omega = 2 * np.pi * np.asarray(frequency, dtype=np.float64)
        return -np.angle(self.response(frequency)) / omega

    def gain(self, frequency: Any) -> np.ndarray:
        """The estimate's amplitude over the true ``q''``'s on a sinusoid of ``frequency`` (Hz)."""
        return np.abs(self.response(frequency))

    def reset(self, mask: Any = None) -> None:
        """Forget the samples: of every row (``mask`` None), or of the rows where ``mask`` (boolean,
        the batch's leading shape) is True. The next :meth:`update` starts their history anew."""
        if mask is None or self._counts is None:
            self._buffer, self._counts = None, None
            return
        mask = np.asarray(mask)
        if mask.dtype != np.bool_ or mask.shape != self._counts.shape:
            raise ValueError(
                f"mask = {mask!r} is invalid; it must be a boolean array of the batch's shape {self._counts.shape}"
            )
        self._counts[mask] = 0
        assert self._buffer is not None
        self._buffer[mask] = 0.0

    def update(self, qd_measured: Any) -> np.ndarray:
        """Take the newest velocity sample(s) and return the acceleration estimate at that time.

        ``qd_measured``: shape ``(n,)`` or ``(..., n)``, finite (rad/s); the same shape at every
        call until a full :meth:`reset`. Returns an array of that shape (rad/s^2)."""
        sample = np.array(qd_measured, dtype=np.float64)
        if sample.ndim < 1 or not np.isfinite(sample).all():
            raise ValueError(f"qd_measured = {qd_measured!r} is invalid; it must be a finite array of shape (..., n)")
        if self._buffer is None or self._counts is None:
            self._buffer = np.zeros(sample.shape[:-1] + (self.window,) + sample.shape[-1:])
            self._counts = np.zeros(sample.shape[:-1], dtype=np.int64)
        elif sample.shape != self._buffer.shape[:-2] + self._buffer.shape[-1:]:
            expected = self._buffer.shape[:-2] + self._buffer.shape[-1:]
            raise ValueError(
                f"qd_measured has shape {sample.shape}; this differentiator's samples have shape {expected} "
                "(reset() to start over with another)"
            )
        buffer = self._buffer
        buffer[..., :-1, :] = buffer[..., 1:, :].copy()
        buffer[..., -1, :] = sample
        np.minimum(self._counts + 1, self.window, out=self._counts)
        weights = self._table[self._counts]  # (..., window)
        return np.einsum("...w,...wn->...n", weights, buffer)


__all__ = ["DEFAULT_ORDER", "DEFAULT_WINDOW", "CausalDifferentiator", "savitzky_golay_slope"]
