"""Realistic sensing on the policy side: transitions estimated from measurements, ground truth out of reach."""

import runpy
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import EXACT_SENSING

import tldr_gym  # noqa: F401
from tldr_gym.controllers.baselines import classical_controller
from tldr_gym.controllers.estimation import TransitionEstimator, polynomial_weights
from tldr_gym.envs.sensing import GROUND_TRUTH_KEYS, MEASURED_KEYS, measured_info
from tldr_gym.evaluation import EvaluateConfig, evaluate
from tldr_gym.evaluation.loop import rollout
from tldr_gym.policies.measured import MODEL_KEYS, MeasuredPolicy, transition_estimator
from tldr_gym.policies.policy import BasePolicy, ControllerPolicy

EXACT = EXACT_SENSING  # the actuation delay is each test's own


@pytest.mark.numeric  # pinv: LAPACK's SVD
def test_polynomial_weights_differentiate_polynomials_exactly():
    offsets = np.arange(-6, 8)
    t = offsets * 0.01
    cubic = 1 + 2 * t - 3 * t**2 + 4 * t**3
    slope_at_half_step = 2 - 6 * 0.005 + 12 * 0.005**2
    # pinv of a 14 x 4 Vandermonde matrix, then weights summing to |w| ~ 60 on values ~1: round-off
    # ~60 eps (measured 2.7e-15 relative, 2e-16 for the value), far inside 1e-9 and 1e-12
    np.testing.assert_allclose(polynomial_weights(offsets, 0.5, 3, 1, 0.01) @ cubic, slope_at_half_step, rtol=1e-9)
    np.testing.assert_allclose(polynomial_weights(offsets, 0.0, 3, 0, 0.01) @ cubic, 1.0, rtol=1e-12)


@pytest.mark.parametrize("delay", [0, 1])
def test_estimated_transitions_match_the_true_ones_when_sensing_is_exact(delay):
    """No noise: the estimate is the env's own transition (the acceleration to the fit's accuracy on
    smooth closed-loop motion, the torques exactly, the actuation delay accounted for)."""
    env = gym.make("tldr_gym/TwoLinkArm-v0", actuation_delay=delay, **EXACT)
    # smooth motion: the ideal-sensing bandwidth (30 rad/s starts with transients a cubic fits less well)
    policy = ControllerPolicy(classical_controller("oracle", env, bandwidth=5.0))
    estimator = transition_estimator(env)
    assert estimator.actuation_delay == delay and estimator.lag == 7
    obs, info = env.reset(seed=3)
    policy.reset(measured_info(info) | {k: info[k] for k in MODEL_KEYS if k in info})
    estimator.reset(info["measured_q"], info["measured_qd"])
    truth, estimates = [], []
    for _ in range(200):
        obs, _, _, _, info = env.step(policy.act(obs))
        policy.observe(measured_info(info) | {k: info[k] for k in MODEL_KEYS if k in info})
        truth.append((info["model_input"], info["joint_torque"]))
        out = estimator.update(info["measured_q"], info["measured_qd"], info["commanded_torque"])
        if out is not None:
            estimates.append(out)
    assert len(estimates) == 200 + 1 - estimator.window + 1  # the reset sample counts
    for k, (x, y) in enumerate(estimates[5:], start=estimator.lag - 1 + 5):
        x_true, y_true = truth[k]
        # the torques and angles are exact up to round-off (sin/cos of the same angles, the torque
        # bookkeeping); the velocities and accelerations carry the polynomial fit's error, not round-off
        np.testing.assert_allclose(y, y_true, atol=1e-12)
        np.testing.assert_allclose(x[:4], x_true[:4], atol=1e-9)  # angles: measured exactly here
        np.testing.assert_allclose(x[4:6], x_true[4:6], atol=1e-4)  # velocities: the fit's value
        np.testing.assert_allclose(x[6:], x_true[6:], atol=1e-2 * (1 + np.abs(x_true[6:]).max()))


def test_the_acceleration_noise_is_the_documented_noise_gain_times_the_velocity_noise():
    est = TransitionEstimator(1, [0], 0.01)
    rng = np.random.default_rng(0)
    est.reset(np.zeros(1), np.zeros(1))
    qdd = []
    for _ in range(4000):
        out = est.update(np.zeros(1), 0.01 * rng.standard_normal(1), np.zeros(1))
        if out is not None:
            qdd.append(out[0][3])
    # a sample std over 4000 seeded draws: the tolerance is statistical, not round-off
    assert np.std(qdd) == pytest.approx(0.01 * est.noise_gain, rel=0.05)
    assert est.noise_gain < 20  # 16.9/s with the defaults: 7x below the raw forward difference's 141/s


def test_bad_estimator_settings_are_refused():
    with pytest.raises(ValueError, match="window = 5 is invalid; valid values are even integers >= 2"):
        TransitionEstimator(2, [0, 1], 0.01, window=5)
    with pytest.raises(ValueError, match=r"order = 9 is invalid; valid range is integers in \[1, 8\]"):
        TransitionEstimator(2, [0, 1], 0.01, window=10, order=9)
    with pytest.raises(ValueError, match="actuation_delay = 2 is invalid"):
        TransitionEstimator(2, [0, 1], 0.01, actuation_delay=2)


class Spy(BasePolicy):
    """Records every info it is handed."""

    def __init__(self):
        self.seen = []

    def reset(self, info):
        self.seen.append(dict(info))

    def act(self, obs):
        return np.zeros(2)

    def observe(self, info):
        self.seen.append(dict(info))


@pytest.mark.parametrize("ground_truth", [False, True])
def test_policies_in_realistic_sensing_see_measurements_and_estimates_only(ground_truth):
    env = gym.make("tldr_gym/TwoLinkArm-v0", sensing="realistic")
    spy = Spy()
    ep = rollout(env, MeasuredPolicy(spy, transition_estimator(env), ground_truth=ground_truth), seed=1, max_steps=40)
    allowed = set(MEASURED_KEYS) | {"model_input", "joint_torque"} | (set(MODEL_KEYS) if ground_truth else set())
    assert set().union(*spy.seen) <= allowed
    assert ("true_weights" in spy.seen[0]) == ground_truth
    truth_only = set(GROUND_TRUTH_KEYS) - {"model_input", "joint_torque"} - set(MODEL_KEYS)
    assert not truth_only & set().union(*spy.seen)
    # the transitions handed over are estimates from noisy measurements, not the simulator's
    handed = [s for s in spy.seen if "model_input" in s]
    assert len(handed) == 40 + 1 - 14 + 1
    assert ep.steps == 40


@pytest.mark.numeric  # the batched and per-episode paths: other kernels
def test_realistic_evaluation_batched_equals_one_at_a_time_and_scores_on_the_truth(tmp_path):
    results = {}
    for batch in (None, 3):
        doc = evaluate(
            EvaluateConfig(
                env_id="tldr_gym/TwoLinkArm-v0",
                methods=["oracle", "regressor"],
                out=str(tmp_path / str(batch)),
                episodes=3,
                sensing="realistic",
                batch_size=batch,
                progress=False,
                n_jobs=1,
            )
        )
        results[batch] = {(r["method"], r["episode"]): r for r in doc["results"]}
        assert "realistic sensing" in doc["table"] and doc["sensing"] == "realistic"
        assert doc["below_the_oracle"] == []  # the oracle is no floor with noisy sensing: no bug check
    for key, single in results[None].items():
        batched = results[3][key]
        # batched vs per-episode over 1000 steps: the tracking loop contracts (stable error dynamics, a
        # converging RLS), so round-off does not grow: measured <= 3e-14 relative (oracle's torque error
        # is round-off itself, ~1e-15, hence the absolute 1e-12); 1e-9 and 1e-6 leave margin
        assert batched["steady_rmse"] == pytest.approx(single["steady_rmse"], rel=1e-9)
        assert batched["torque_error"] == pytest.approx(single["torque_error"], rel=1e-6, abs=1e-12)
    oracle = [r for k, r in results[None].items() if k[0] == "oracle"]
    # the oracle's model is the true one: on the true transitions its torque error is round-off,
    # though it tracks worse than in ideal sensing (actuator noise, noisy feedback: about 6e-4 rad at
    # realistic sensing's 30 rad/s against 2e-5)
    assert all(r["torque_error"] < 1e-12 and r["steady_rmse"] > 1e-4 for r in oracle)


def test_realistic_sensing_floors_the_least_squares_models_noise_variance():
    from tldr_gym.defaults import DEFAULTS
    from tldr_gym.policies.methods import make_policy

    env = gym.make("tldr_gym/TwoLinkArm-v0")
    for method, kwargs in (("regressor", {}), ("tldr", {"checkpoints": "pretrained"})):
        ideal = make_policy(method, env, **kwargs).controller.model
        real = make_policy(method, env, noise_var=DEFAULTS.realistic_noise_var, **kwargs).controller.model
        assert ideal.noise_var < 1e-3 and real.noise_var == DEFAULTS.realistic_noise_var == 1.0


@pytest.mark.parametrize("sensing", ["ideal", "realistic"])
def test_the_friction_oracle_is_the_true_model_of_an_env_with_friction(tmp_path, sensing):
    doc = evaluate(
        EvaluateConfig(
            env_id="tldr_gym/TwoLinkArm-v0",
            methods=["oracle", "nominal"],
            out=str(tmp_path),
            episodes=2,
            scenario="friction",
            sensing=sensing,
            progress=False,
            n_jobs=1,
        )
    )
    rows = {s["method"]: s for s in doc["summary"]}
    assert rows["oracle"]["median_torque_error"] < 1e-12  # the friction law is part of its model
    if sensing == "ideal":
        assert rows["oracle"]["median_steady_rmse"] < 5e-5 < rows["nominal"]["median_steady_rmse"]
    assert "friction" in doc["table"]


LOOP = Path(__file__).resolve().parents[1] / "docs" / "realistic_sensing_loop.py"


def steady_rmse(errors):
    return float(np.sqrt(np.mean(np.square(errors[500:]))))


def test_the_documented_users_loop_adapts_from_the_measurements_and_beats_the_nominal():
    loop = runpy.run_path(str(LOOP), run_name="loop")
    ctrl, errors = loop["ctrl"], loop["errors"]
    assert ctrl.sensing == "realistic" and ctrl.estimator.actuation_delay == 0
    assert ctrl.model.adapted and ctrl.model.n_updates > 900  # every estimated transition after K
    assert np.abs(ctrl.model.predictor.weights - ctrl.model.prior_weights).max() > 1e-3  # moved from the prior
    # the same episode under the nominal model (never adapted), through the same loop
    env = gym.make("tldr_gym/TwoLinkArm-v0", sensing="realistic")
    nominal = classical_controller("nominal", env)
    obs, info = env.reset(seed=0)
    nominal.reset(measured_info(info))
    nominal_errors = []
    for _ in range(1000):
        obs, _, _, _, info = env.step(nominal(obs))
        nominal.observe(measured_info(info))
        nominal_errors.append(info["tracking_error"])
    # the harness's realistic numbers on the arm: about 0.012 rad against 0.064
    assert steady_rmse(errors) < 0.5 * steady_rmse(nominal_errors)


@pytest.mark.parametrize("method", ["regressor", "oracle"])
def test_a_realistic_controller_refuses_the_ground_truth_and_names_it(method):
    env = gym.make("tldr_gym/TwoLinkArm-v0", sensing="realistic")
    ctrl = classical_controller(method, env)
    assert ctrl.sensing == "realistic"
    obs, info = env.reset(seed=0)
    if method == "oracle":  # a reset's ground truth is the true model and the actuators': what the oracle reads
        ctrl.reset(info)
    else:
        with pytest.raises(ValueError, match=r"ground truth \('actuator_gain'.*\).*; pass tldr_gym.envs.measured_info"):
            ctrl.reset(info)
    ctrl.reset(measured_info(info))
    obs, _, _, _, info = env.step(ctrl(obs))
    with pytest.raises(ValueError, match=r"'joint_torque', 'model_input'"):
        ctrl.observe(info)
    ctrl.observe(measured_info(info))
    # the oracle reads its true model by definition, the others nothing of the ground truth
    truth = {k: info[k] for k in MODEL_KEYS if k in info}
    if method == "oracle":
        ctrl.observe({**measured_info(info), **truth})
    else:
        with pytest.raises(ValueError, match="'params', 'true_weights'"):
            ctrl.observe({**measured_info(info), **truth})


def test_an_ideal_controller_refuses_a_realistic_envs_info_and_a_missing_transition():
    ideal = gym.make("tldr_gym/TwoLinkArm-v0")
    ctrl = classical_controller("regressor", ideal)
    assert ctrl.sensing == "ideal" and ctrl.estimator is None
    real = gym.make("tldr_gym/TwoLinkArm-v0", sensing="realistic")
    obs, info = real.reset(seed=0)
    ctrl.reset(info)
    obs, _, _, _, info = real.step(ctrl(obs))
    with pytest.raises(ValueError, match="realistic sensing .*'measured_q'.*sensing='realistic'"):
        ctrl.observe(info)
    with pytest.raises(ValueError, match="realistic sensing .*'measured_q'"):
        ctrl.observe(measured_info(info))
    obs, info = ideal.reset(seed=0)
    obs, _, _, _, info = ideal.step(ctrl(obs))
    with pytest.raises(ValueError, match="info has no 'model_input'"):
        ctrl.observe(measured_info(info))
    ctrl.observe(info)
    with pytest.raises(ValueError, match="score_from scores the model on the simulator's true transitions"):
        ControllerPolicy(classical_controller("regressor", real), score_from=3)
