"""Filtered regression: both sides of y = V(x) w low-pass filtered, learned from raw differences."""

import math

import gymnasium as gym
import numpy as np
import pytest
from conftest import EXACT_SENSING

import tldr_gym  # noqa: F401
from tldr_gym.controllers.adaptation import LinearRLSModel
from tldr_gym.controllers.baselines import classical_controller, weight_prior
from tldr_gym.controllers.estimation import DIFFERENCE, TransitionEstimator, estimator_for
from tldr_gym.controllers.filtering import RegressionFilter
from tldr_gym.envs.sensing import measured_info
from tldr_gym.policies.measured import MODEL_KEYS

EXACT = EXACT_SENSING


def oracle_run(levels, steps, seed=3):
    """Measured infos and true transitions of an arm episode under the oracle."""
    env = gym.make("tldr_gym/TwoLinkArm-v0", **levels)
    ctrl = classical_controller("oracle", env)
    obs, info = env.reset(seed=seed)
    ctrl.reset(measured_info(info) | {k: info[k] for k in MODEL_KEYS if k in info})
    first, infos = info, []
    for _ in range(steps):
        obs, _, _, _, info = env.step(ctrl(obs))
        ctrl.observe(measured_info(info) | {k: info[k] for k in MODEL_KEYS if k in info})
        infos.append(info)
    return env, first, infos


def fitted_weights(env, first, infos, estimator, row_filter):
    """The regressor's weights after learning the episode's estimated transitions."""
    system = env.unwrapped.system
    mean, cov = weight_prior(system)
    model = LinearRLSModel(system.features, mean, cov, shots=system.rank, forgetting=1.0, row_filter=row_filter)
    estimator.reset_from(first)
    for info in infos:
        out = estimator.observe_info(measured_info(info))
        if out is not None:
            model.observe(*out)
    assert model.adapted
    return model.predictor.weights, np.asarray(infos[-1]["true_weights"])


def test_the_difference_estimator_gives_the_envs_own_transitions_when_sensing_is_exact():
    env, first, infos = oracle_run(EXACT, 100)
    est = estimator_for(env, classical_controller("regressor", env).model)
    assert (est.window, est.order, est.lag) == (DIFFERENCE["window"], DIFFERENCE["order"], 1)
    est.reset_from(first)
    for k, info in enumerate(infos):
        out = est.observe_info(measured_info(info))
        assert out is not None  # one step late: from the first step on
        truth = infos[k]  # the transition of step k, complete once the sample after it is in
        x, y = out
        # the forward difference of exact velocities is the explicit step's acceleration up to
        # round-off (|q'| ~ 1 rad/s over dt = 10 ms: ~1e-13 rad/s^2); angles from a 32-bit count
        np.testing.assert_allclose(y, truth["joint_torque"], atol=1e-12)
        np.testing.assert_allclose(x[:4], truth["model_input"][:4], atol=1e-8)
        np.testing.assert_allclose(x[4:], truth["model_input"][4:], atol=1e-9 * (1 + np.abs(x[4:]).max()))


def test_filtered_regression_recovers_the_true_weights_from_exact_measurements():
    env, first, infos = oracle_run(EXACT, 400)
    dt = env.unwrapped.dt
    filt = RegressionFilter(10.0, dt)
    filtered, w_true = fitted_weights(env, first, infos, estimator_for(env, type("M", (), {"row_filter": filt})), filt)
    raw, _ = fitted_weights(env, first, infos, TransitionEstimator(2, [0, 1], dt, **DIFFERENCE), None)

    def error(w):
        return float(np.linalg.norm(w - w_true) / np.linalg.norm(w_true))

    # F[y] = F[V] w is an identity: what is left is the prior's pull on the least excited weight (a
    # damping term), as with the exact unfiltered rows (measured 1.3e-4 filtered, 8.7e-5 unfiltered)
    assert error(filtered) < 3e-4 and error(filtered) < 3 * error(raw)


def test_filtered_regression_is_far_less_biased_than_savitzky_golay_under_velocity_noise():
    levels = {**EXACT, "velocity_noise": 0.01}
    env, first, infos = oracle_run(levels, 600)
    dt = env.unwrapped.dt
    smoothed, _ = fitted_weights(env, first, infos, TransitionEstimator(2, [0, 1], dt), None)
    filt = RegressionFilter(10.0, dt)
    filtered, w_true = fitted_weights(env, first, infos, TransitionEstimator(2, [0, 1], dt, **DIFFERENCE), filt)
    raw, _ = fitted_weights(env, first, infos, TransitionEstimator(2, [0, 1], dt, **DIFFERENCE), None)

    def error(w):
        return float(np.linalg.norm(w - w_true) / np.linalg.norm(w_true))

    # seeded noise, so the errors are measured values: 0.45 with raw differences, 0.046 Savitzky-Golay,
    # 9e-4 filtered (50x less); the bounds leave 2x and 10x margins
    assert error(filtered) < 0.2 * error(smoothed) < 0.2 * error(raw)
    assert error(filtered) < 1e-2


def test_the_filters_noise_gain_is_its_documented_value_and_far_below_savitzky_golays():
    filt = RegressionFilter(10.0, 0.01)
    filt.reset(1)
    rng = np.random.default_rng(0)
    noise = 0.01 * rng.standard_normal(20001)
    out = []
    for k in range(20000):
        _, z = filt.step(None, np.zeros((1, 1, 1)), np.array([[(noise[k + 1] - noise[k]) / 0.01]]))
        out.append(z[0, 0])
    # a sample std over 20000 seeded draws after the filter's start: the tolerance is statistical
    assert np.std(out[200:]) == pytest.approx(0.01 * filt.noise_gain(), rel=0.05)
    assert filt.noise_gain() == pytest.approx(math.sqrt(0.01 * 10.0**3 / 4), rel=0.1)  # the docstring's 1.6/s
    assert filt.noise_gain() < 0.1 * TransitionEstimator(1, [0], 0.01).noise_gain


@pytest.mark.parametrize(
    "bandwidth, dt, message",
    [
        (0.0, 0.01, r"filter bandwidth = 0.0 is invalid; valid range is \(0, pi / dt = 314.159"),
        (-1.0, 0.01, r"filter bandwidth = -1.0 is invalid"),
        (400.0, 0.01, r"filter bandwidth = 400.0 is invalid; valid range is \(0, pi / dt"),
        (float("nan"), 0.01, r"filter bandwidth = nan is invalid"),
        (10.0, 0.0, r"dt = 0.0 is invalid; valid range is \(0, inf\)"),
    ],
)
def test_bad_filter_settings_are_refused_by_name(bandwidth, dt, message):
    with pytest.raises(ValueError, match=message):
        RegressionFilter(bandwidth, dt)


def test_realistic_least_squares_models_filter_and_the_gradient_learners_smooth():
    from tldr_gym.policies.methods import make_policy

    env = gym.make("tldr_gym/TwoLinkArm-v0", sensing="realistic")
    for method in ("regressor", "tldr", "tldr-rb"):
        ctrl = make_policy(method, env, checkpoints="pretrained").controller
        assert ctrl.model.row_filter is not None and ctrl.estimator.window == 2
    maml = make_policy("maml", env, checkpoints="pretrained").controller
    assert maml.estimator.window == 14
    ideal = make_policy("regressor", gym.make("tldr_gym/TwoLinkArm-v0")).controller
    assert ideal.model.row_filter is None and ideal.estimator is None


def test_the_evidence_recovers_a_known_noise_variance():
    from tldr_gym.controllers.adaptation import evidence_noise_var

    rng = np.random.default_rng(1)
    r, n_rows, batch = 6, 400, 3
    prior_cov = np.diag(rng.uniform(0.5, 2.0, r))
    a = rng.standard_normal((batch, n_rows, r))
    w = rng.multivariate_normal(np.zeros(r), prior_cov, size=batch)
    noise = np.array([1e-4, 1e-2, 1.0])
    b = np.einsum("bnr,br->bn", a, w) + np.sqrt(noise)[:, None] * rng.standard_normal((batch, n_rows))
    s = evidence_noise_var(a, b, np.zeros(r), prior_cov)
    # seeded draws of 400 rows: the estimate's sampling error is about sqrt(2 / 394) = 7%, the grid's 6%
    np.testing.assert_allclose(s, noise, rtol=0.25)


def test_an_estimated_noise_variance_frees_exact_measurements_from_the_prior_and_batches_alike():
    from tldr_gym.policies.batched import BatchedLinearRLS

    env, first, infos = oracle_run(EXACT, 300)
    system, dt = env.unwrapped.system, env.unwrapped.dt
    mean, cov = weight_prior(system)
    w_true = np.asarray(infos[-1]["true_weights"])
    fits = {}
    for estimate in (False, True):
        filt = RegressionFilter(10.0, dt)
        model = LinearRLSModel(
            system.features,
            mean,
            cov,
            shots=system.rank,
            noise_var=1.0 if not estimate else 1e-8,
            row_filter=filt,
            estimate_noise=estimate,
        )
        batched = BatchedLinearRLS(model, 2)
        est = TransitionEstimator(2, [0, 1], dt, **DIFFERENCE)
        est.reset_from(first)
        for k, info in enumerate(infos):
            x, y = est.observe_info(measured_info(info))
            model.observe(x, y)
            if k == system.rank:  # the first fit is the evidence's
                assert not estimate or model.episode_noise_var < 1e-4
            batched.observe(np.stack([x, x]), np.stack([y, y]), np.ones(2, dtype=bool), {})
        # the batch's fit and RLS are the per-episode model's arithmetic on a batch: equal to round-off
        # (one LAPACK solve per episode either way; measured equal)
        np.testing.assert_allclose(batched.weights, np.stack([model.predictor.weights] * 2), rtol=1e-9)
        np.testing.assert_allclose(batched.episode_noise_var, model.episode_noise_var, rtol=1e-12)
        fits[estimate] = float(np.linalg.norm(model.predictor.weights - w_true) / np.linalg.norm(w_true))
    # exact rows: the fixed variance of 1 N^2 m^2 holds the weights near the prior (measured 3.3e-2 after
    # 300 steps); the estimate falls to its floor and the data speak (measured 1.2e-8)
    assert fits[True] < 0.05 * fits[False]


GAIN_ONLY = {**EXACT, "torque_gain_error": 0.05}


@pytest.mark.parametrize("estimate_noise", [False, True])
def test_the_regressor_estimates_the_actuator_gains_and_the_oracle_knows_them(estimate_noise):
    from tldr_gym.defaults import DEFAULTS
    from tldr_gym.evaluation.loop import rollout
    from tldr_gym.policies.measured import MeasuredPolicy, transition_estimator
    from tldr_gym.policies.policy import ControllerPolicy

    env = gym.make("tldr_gym/TwoLinkArm-v0", **GAIN_ONLY)
    rmse, gains = {}, {}
    runs = [("oracle", True), ("regressor", True), ("regressor", False)]
    try:
        object.__setattr__(DEFAULTS, "estimate_noise", estimate_noise)
        for method, with_gains in runs:
            object.__setattr__(DEFAULTS, "estimate_gains", with_gains)
            # the ideal-sensing bandwidth, where feedback leaves the gain error to the model
            ctrl = classical_controller(method, env, bandwidth=DEFAULTS.bandwidth)
            policy = MeasuredPolicy(ControllerPolicy(ctrl), transition_estimator(env), ground_truth=method == "oracle")
            ep = rollout(env, policy, seed=5)
            rmse[method, with_gains] = float(np.sqrt(np.mean(np.square(ep["tracking_error"][500:]))))
            gains[method, with_gains] = ctrl.model.actuator_gains
    finally:
        object.__setattr__(DEFAULTS, "estimate_noise", False)
        object.__setattr__(DEFAULTS, "estimate_gains", True)
    true_gain = env.unwrapped.actuator_gain
    assert abs(true_gain[0] / true_gain[1] - 1) > 0.04  # this episode's actuators differ by 4.6%
    np.testing.assert_array_equal(gains["oracle", True], true_gain)
    assert gains["regressor", False] is None
    # knowing the gains, the oracle tracks as with exact actuators (2e-5 rad), not at the 1e-2 the
    # gain error gave it before
    assert rmse["oracle", True] < 1e-4
    # a common scale of the weights and the gains is not identifiable (the prior sets it); their
    # ratio is. Measured on this seeded episode: with the fixed noise variance the prior holds the
    # ratio halfway (0.977 for 0.954) and tracking is no better (1.3e-2 either way); with the
    # estimated one the ratio is exact to 1e-5 and tracking at the oracle's 2e-5 against 4.0e-3
    ratio = gains["regressor", True][0] / gains["regressor", True][1]
    if estimate_noise:
        assert ratio == pytest.approx(true_gain[0] / true_gain[1], abs=1e-4)
        assert rmse["regressor", True] < 1e-4 < 1e-3 < rmse["regressor", False]
    else:
        assert abs(ratio - 1) < abs(true_gain[0] / true_gain[1] - 1)  # pulled towards the truth


def test_a_chain_with_one_actuator_estimates_no_gain():
    from tldr_gym.controllers.estimation import realistic_learning

    for env_id in ("tldr_gym/Acrobot-v0", "tldr_gym/Pendulum-v0"):
        assert "gain_std" not in realistic_learning(gym.make(env_id, sensing="realistic"))
    assert realistic_learning(gym.make("tldr_gym/TwoLinkArm-v0", sensing="realistic"))["gain_std"] > 0
    assert "gain_std" not in realistic_learning(gym.make("tldr_gym/TwoLinkArm-v0", **EXACT))


@pytest.mark.parametrize("gain_std", [0.0, 1.0, -0.1, float("nan")])
def test_a_bad_gain_prior_is_refused_by_name(gain_std):
    env = gym.make("tldr_gym/TwoLinkArm-v0")
    system = env.unwrapped.system
    mean, cov = weight_prior(system)
    with pytest.raises(ValueError, match=r"gain_std = .* is invalid; valid range is \(0, 1\)"):
        LinearRLSModel(system.features, mean, cov, shots=7, actuated=[0, 1], gain_std=gain_std)
    with pytest.raises(ValueError, match="needs the actuated joints .actuated., at least two"):
        LinearRLSModel(system.features, mean, cov, shots=7, gain_std=0.03)


@pytest.mark.parametrize("estimate_noise", [False, True])
def test_a_fit_that_cannot_be_made_keeps_the_prior_warns_once_and_batches_alike(estimate_noise):
    from tldr_gym.policies.batched import BatchedLinearRLS

    env = gym.make("tldr_gym/TwoLinkArm-v0")
    system = env.unwrapped.system
    mean, cov = weight_prior(system)
    model = LinearRLSModel(
        system.features, mean, cov, shots=3, row_filter=RegressionFilter(10.0, 0.01), estimate_noise=estimate_noise
    )
    batched = BatchedLinearRLS(model, 2)
    x = np.array([0.1, 0.2, 0.9, 0.95, 0.3, -0.2, 1.0, -1.0])
    huge = np.concatenate([x[:4], [1e200, -1e200, 1e200, 1e200]])  # finite, but its features overflow
    y = np.array([1.0, -1.0])
    with (
        pytest.warns(RuntimeWarning, match="fit on 3 transitions is not finite.*stays at its prior") as caught,
        np.errstate(all="ignore"),  # the features' own overflow (NumPy's warnings, not the model's)
    ):
        for _ in range(6):
            model.observe(huge, y)
            batched.observe(np.stack([huge, huge]), np.stack([y, y]), np.ones(2, dtype=bool), {})
    fit_warnings = [w for w in caught if "is not finite" in str(w.message)]
    assert len(fit_warnings) == 2  # once per episode: the single model's and the batch's
    assert not model.adapted and not batched.adapted.any()
    np.testing.assert_array_equal(model.predictor.weights, mean)
    np.testing.assert_array_equal(batched.weights, np.stack([mean, mean]))
    assert np.isfinite(model.predict_unchecked(x)).all()


def test_the_predictive_interval_of_a_realistic_model_is_calibrated_and_batches_alike():
    from tldr_gym.evaluation.loop import rollout, rollout_batch
    from tldr_gym.policies.measured import MeasuredBatchedPolicy, MeasuredPolicy, transition_estimator
    from tldr_gym.policies.methods import batched_policy, make_policy
    from tldr_gym.policies.policy import ControllerPolicy

    env = gym.make("tldr_gym/TwoLinkArm-v0", sensing="realistic")
    ctrl = classical_controller("regressor", env)
    rollout(env, MeasuredPolicy(ControllerPolicy(ctrl), transition_estimator(env)), seed=3)
    single = ctrl.model
    # seeded noise, so a measured value (0.974 on this episode; 0.945-0.983 over 20 test episodes in
    # benchmarks/calibration.py): a calibrated 2-std interval holds 95% of the rows; the fixed noise
    # variance's interval held 100%, an evidence estimate's 47-63%
    assert 0.92 < single.interval_coverage < 0.995
    assert single.predictive_std.shape == (2,) and np.all(single.predictive_std > 0)

    from gymnasium.vector import AutoresetMode

    envs = gym.make_vec(
        "tldr_gym/TwoLinkArm-v0",
        2,
        vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode.DISABLED,
        sensing="realistic",
    )
    policy = batched_policy("regressor", envs, seed=[3, 4])
    rollout_batch(envs, MeasuredBatchedPolicy(policy, transition_estimator(envs)), [3, 4], max_steps=1000)
    batched = policy.controller.model
    # the same elementwise arithmetic on the same innovations (the batch's RLS is the episode's, to
    # round-off: measured equal): equal to 1e-9
    np.testing.assert_allclose(batched.predictive_std[0], single.predictive_std, rtol=1e-9)
    assert batched.interval_coverage[0] == pytest.approx(single.interval_coverage, abs=0.01)
    assert make_policy("regressor", gym.make("tldr_gym/TwoLinkArm-v0")).controller.model.predictive_std is None
