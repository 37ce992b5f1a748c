"""The causal differentiator against known signals: exactness on polynomials, delay and gain on
sinusoids, noise gain, causality, batches and the env's own acceleration label.

The estimate is an FIR filter from pinv: weights with sum |w| <= 667 (window 12, order 3, dt 0.01) on
samples of size ~1, so two computations of it differ by <= ~667 eps |x| ~ 2e-13 (times |x| where larger);
each tolerance below is that bound with margin. Causality and reset are bitwise (same path and inputs).
"""

import gymnasium as gym
import numpy as np
import pytest

from tldr_gym.controllers.differentiator import CausalDifferentiator

DT = 0.01


def estimates(diff, samples):
    return np.array([diff.update(s) for s in samples])


@pytest.mark.parametrize(("window", "order"), [(2, 1), (6, 1), (10, 2), (12, 3)])
def test_exact_on_a_velocity_ramp_once_the_window_is_full(window, order):
    t = np.arange(60) * DT
    qd = np.stack([0.3 + 2.0 * t, -1.0 - 0.5 * t], axis=1)  # constant accelerations 2 and -0.5
    out = estimates(CausalDifferentiator(DT, window, order), qd)
    # exact in exact arithmetic: round-off <= ~667 eps * |qd| (qd <= 1.5), far inside 1e-9
    np.testing.assert_allclose(out[window - 1 :], np.tile([2.0, -0.5], (60 - window + 1, 1)), atol=1e-9)
    np.testing.assert_array_equal(out[0], 0.0)  # one sample: no slope yet
    np.testing.assert_allclose(out[1], [2.0, -0.5], atol=1e-9)  # two samples: the backward difference


def test_order_two_is_exact_on_an_acceleration_ramp_and_order_one_lags_it():
    t = np.arange(80) * DT
    qd = 1.5 * t**2  # q'' = 3 t
    for order, lag in ((2, 0.0), (1, (10 - 1) * DT / 2)):
        out = estimates(CausalDifferentiator(DT, 10, order), qd[:, None])[:, 0]
        np.testing.assert_allclose(out[9:], 3 * (t[9:] - lag), atol=1e-8)  # exact up to ~1e-13 round-off


@pytest.mark.parametrize(("window", "order"), [(2, 1), (8, 1), (10, 2), (16, 2)])
@pytest.mark.parametrize("frequency", [0.2, 1.0, 3.0])
def test_on_a_sinusoid_the_estimate_is_the_true_acceleration_delayed_and_scaled_as_documented(window, order, frequency):
    diff = CausalDifferentiator(DT, window, order)
    omega = 2 * np.pi * frequency
    t = np.arange(int(3 / frequency / DT) + window) * DT
    out = estimates(diff, np.cos(omega * t)[:, None])[window:, 0]
    tail = t[window:]
    delay, gain = float(diff.delay(frequency)), float(diff.gain(frequency))
    # q' = cos(w t): q'' = -w sin(w t); the estimate is gain * q''(t - delay) exactly (an FIR filter)
    # gain and delay are the same weights' frequency response: equal up to the FIR's round-off, ~1e-13
    np.testing.assert_allclose(out, -gain * omega * np.sin(omega * (tail - delay)), atol=1e-9 * omega)
    bias = np.sqrt(np.mean((out + omega * np.sin(omega * tail)) ** 2)) / omega  # error over the amplitude
    assert bias <= abs(gain - 1) + omega * abs(delay) + 1e-9
    if order == 1:
        assert delay == pytest.approx((window - 1) * DT / 2, rel=1e-6)  # the window's centre (linear phase)


def test_the_defaults_lag_under_a_millisecond_below_one_hertz():
    diff = CausalDifferentiator(DT)
    assert (diff.window, diff.order) == (10, 2)
    assert np.all(np.abs(diff.delay([0.1, 0.5, 1.0])) < 1.1e-3)
    assert np.all(np.abs(diff.gain([0.1, 0.5, 1.0]) - 1) < 0.03)
    assert diff.noise_gain == pytest.approx(40.7, abs=0.05)  # the documented value, to its 3 digits


@pytest.mark.parametrize(("window", "order"), [(2, 1), (10, 2), (16, 1)])
def test_white_velocity_noise_comes_out_scaled_by_the_noise_gain(window, order):
    diff = CausalDifferentiator(DT, window, order)
    noise = np.random.default_rng(0).normal(0.0, 0.01, (20_000, 2))
    out = estimates(diff, noise)[window:]
    assert out.std() == pytest.approx(0.01 * diff.noise_gain, rel=0.03)  # statistical: 20000 seeded draws
    if (window, order) == (2, 1):
        assert diff.noise_gain == pytest.approx(np.sqrt(2) / DT)  # pinv's weights +-1/dt to round-off


def test_causal_a_future_sample_leaves_every_past_estimate_unchanged():
    rng = np.random.default_rng(1)
    samples = rng.normal(size=(50, 3))
    before = estimates(CausalDifferentiator(DT), samples)
    changed = samples.copy()
    changed[30] += 100.0
    after = estimates(CausalDifferentiator(DT), changed)
    np.testing.assert_array_equal(before[:30], after[:30])
    assert np.all(after[30] != before[30])


@pytest.mark.numeric  # a batch's matrix product vs a row's: other BLAS kernels
def test_a_batch_is_its_rows_one_by_one_and_reset_by_mask_restarts_only_those():
    rng = np.random.default_rng(2)
    samples = rng.normal(size=(40, 4, 2))  # 40 steps of 4 episodes of 2 joints
    batch = CausalDifferentiator(DT)
    out = estimates(batch, samples[:25])
    for i in range(4):  # sums reordered: <= 400 eps * 3 ~ 3e-13 on N(0, 1) samples (window 10, order 2)
        np.testing.assert_allclose(out[:, i], estimates(CausalDifferentiator(DT), samples[:25, i]), atol=1e-12)
    mask = np.array([False, True, False, False])
    batch.reset(mask)
    rest = estimates(batch, samples[25:])
    fresh = estimates(CausalDifferentiator(DT), samples[25:, 1])
    np.testing.assert_allclose(rest[:, 1], fresh, atol=1e-12)
    single = CausalDifferentiator(DT)
    np.testing.assert_allclose(rest[:, 0], estimates(single, samples[:, 0])[25:], atol=1e-12)
    batch.reset()
    np.testing.assert_array_equal(batch.update(np.ones(3)), 0.0)  # a full reset takes any shape


def test_the_backward_difference_of_the_observed_velocities_is_the_envs_acceleration_label():
    env = gym.make("tldr_gym/TwoLinkArm-v0")
    obs, _ = env.reset(seed=0)
    diff = CausalDifferentiator(env.unwrapped.dt, window=2, order=1)
    diff.update(obs[4:6])
    for a in np.random.default_rng(0).uniform(-10, 10, (50, 2)):
        obs, *_, info = env.step(a)
        # the backward difference of qd1 = qd0 + dt qacc (semi-implicit Euler): cancellation ~eps |qd| / dt,
        # ~1e-12 at 30 rad/s
        np.testing.assert_allclose(diff.update(obs[4:6]), info["qacc"], rtol=0, atol=1e-9)


def test_bad_arguments_raise_naming_them():
    for kwargs, message in [
        ({"dt": 0.0}, r"dt = 0.0 is invalid; valid range is \(0, inf\)"),
        ({"dt": "0.01"}, r"dt = '0.01' is invalid"),
        ({"dt": DT, "window": 1}, r"window = 1 is invalid.*\[2, inf\)"),
        ({"dt": DT, "window": 4, "order": 4}, r"order = 4 is invalid.*\[1, 3\]"),
        ({"dt": DT, "order": 0}, r"order = 0 is invalid"),
    ]:
        with pytest.raises(ValueError, match=message):
            CausalDifferentiator(**kwargs)
    diff = CausalDifferentiator(DT)
    diff.update(np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"shape \(2,\); this differentiator's samples have shape \(3, 2\)"):
        diff.update(np.zeros(2))
    with pytest.raises(ValueError, match=r"(?s)qd_measured = .* finite"):
        diff.update(np.full((3, 2), np.nan))
    with pytest.raises(ValueError, match=r"mask = .* boolean array of the batch's shape \(3,\)"):
        diff.reset(np.array([1, 0, 0]))
