"""Swing-up control: the dynamics read off a model, energy shaping and LQR, the fallback, and one
episode of every method."""

import math

import gymnasium as gym
import numpy as np
import pytest

from tldr_gym.controllers.adaptation import FixedModel, TrueModel
from tldr_gym.controllers.models import TorqueFunction
from tldr_gym.controllers.swingup import ModelDynamics, ModelFailed, SwingupController, swingup_controller
from tldr_gym.envs.sensing import measured_info
from tldr_gym.evaluation.swingup import (
    SWINGUP_METHODS,
    evaluate_swingup,
    run_swingup_episode,
    summarise,
    swingup_method_model,
    wilson_interval,
)


def _oracle(env_id, seed=0, **kwargs):
    env = gym.make(env_id, **kwargs)
    _, info = env.reset(seed=seed)
    system = env.unwrapped.system
    model = TrueModel(system.features, system.weights(system.distribution.mean()))
    model.reset(info)
    return env, model


def test_dynamics_of_the_true_model_are_the_closed_form_acrobot():
    env, model = _oracle("tldr_gym/AcrobotSwingup-v0", seed=3)
    base = env.unwrapped
    p, g = base.params, base.gravity
    dynamics = ModelDynamics(model, 2)
    rng = np.random.default_rng(0)
    a, b = p.mass1 * p.com1 + p.mass2 * p.length1, p.mass2 * p.com2
    for q, qd in zip(rng.uniform(-math.pi, math.pi, (5, 2)), rng.normal(0, 2, (5, 2))):
        d = dynamics.at(q, qd)
        # M from differences of two model outputs of order 10 N m: cancellation leaves ~1e-15 x 10
        np.testing.assert_allclose(d.mass, base.system.mass_matrix(p, q), rtol=0, atol=1e-12)
        kinetic = 0.5 * qd @ base.system.mass_matrix(p, q) @ qd
        potential = g * (a * (1 - math.cos(q[0])) + b * (1 - math.cos(q[0] + q[1])))
        # 8-node Gauss-Legendre on trigonometric integrands of frequency <= 2 pi: relative error
        # below pi^16 / 16! ~ 5e-6, whatever the CPU (rounding is 1e-15)
        assert d.energy == pytest.approx(kinetic + potential, rel=1e-5, abs=1e-5)
    assert dynamics.potential(base.upright) == pytest.approx(2 * g * (a + b), rel=1e-5)


def test_linearisation_at_upright_is_the_simulators():
    env, model = _oracle("tldr_gym/AcrobotSwingup-v0", seed=5)
    base = env.unwrapped
    a, b = ModelDynamics(model, 2).linearisation(base.upright, (1,))
    for x0, u in (([0.01, 0, 0, 0], 0.0), ([0, 0.01, 0, 0], 0.0), ([0, 0, 0.1, 0], 0.0), ([0, 0, 0, 0], 1.0)):
        env.reset(seed=5)
        x0 = np.array(x0)
        base.data.qpos[:], base.data.qvel[:] = np.asarray(base.upright) + x0[:2], x0[2:]
        import mujoco

        mujoco.mj_forward(base.model, base.data)
        _, _, _, _, info = env.step(np.array([u]))
        # central differences of step 1e-4 on smooth dynamics: O(1e-8) truncation, O(1e-11) rounding;
        # the linear model's own error at these offsets is O(offset^2) ~ 1e-4 of the 0.1-1 rad/s^2
        np.testing.assert_allclose(info["qacc"], a[2:] @ x0 + b[2:, 0] * u, rtol=0, atol=2e-4)


def test_the_oracle_swings_the_pendulum_up_and_balances():
    env = gym.make("tldr_gym/PendulumSwingup-v0", split="test")
    result = evaluate_swingup(env, "oracle", episodes=2, first_seed=100)
    assert result["success_rate"] == 1.0 and result["fallbacks"] == 0
    assert 0 < result["median_time_to_upright"] < 8


@pytest.mark.parametrize("env_id", ["tldr_gym/PendulumSwingup-v0", "tldr_gym/AcrobotSwingup-v0"])
def test_a_model_without_usable_dynamics_gets_the_damping_law_never_nan(env_id):
    env = gym.make(env_id)
    base = env.unwrapped
    n = base.n_dof
    nan_model = FixedModel(TorqueFunction(lambda x: np.full((len(x), n), np.nan)))
    negative = FixedModel(TorqueFunction(lambda x: -x[:, 3 * n :]))  # M = -I: not positive definite
    for model in (nan_model, negative):
        ctrl = SwingupController(base.system, model, base.torque_limits, base.upright, sample_time=base.dt)
        obs, info = env.reset(seed=0)
        ctrl.reset(info)
        with pytest.warns(ModelFailed) as caught:
            for _ in range(20):
                action = ctrl(obs)
                assert np.all(np.isfinite(action))
                obs, *_, info = env.step(action)
                ctrl.observe(info)
        assert len(caught) == 1 and ctrl.fallbacks == 20  # warned once per episode, counted every step


def test_bad_input_is_refused():
    env = gym.make("tldr_gym/PendulumSwingup-v0")
    base = env.unwrapped
    model = swingup_method_model("nominal", env)
    ctrl = swingup_controller(env, model)
    with pytest.raises(ValueError, match="observation must have shape"):
        ctrl(np.zeros(6))
    with pytest.raises(ValueError, match="finite"):
        ctrl.act(np.array([math.nan]), np.zeros(1))
    with pytest.raises(ValueError, match="no swing-up env"):
        swingup_controller(gym.make("tldr_gym/Pendulum-v0"), model)
    with pytest.raises(ValueError, match="upright"):
        SwingupController(base.system, model, base.torque_limits, (math.pi, 0.0))
    with pytest.raises(ValueError, match="'pd' has no model"):
        swingup_method_model("pd", env)


def test_realistic_sensing_learns_from_measurements_only():
    env = gym.make("tldr_gym/PendulumSwingup-v0", sensing="realistic")
    ctrl = swingup_controller(env, swingup_method_model("regressor", env))
    assert ctrl.sensing == "realistic"
    _, info = env.reset(seed=0)
    with pytest.raises(ValueError, match="ground truth"):
        ctrl.reset(info)
    ctrl.reset(measured_info(info))
    episode = run_swingup_episode(env, ctrl, seed=1)
    assert episode["steps"] == 1000 and math.isfinite(episode["effort"])


def test_wilson_interval_and_summary():
    low, high = wilson_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(0.2775, abs=1e-4)
    low, high = wilson_interval(10, 10)
    assert high == 1.0 and low == pytest.approx(1 - 0.2775, abs=1e-4)
    with pytest.raises(ValueError, match="at least one episode"):
        wilson_interval(0, 0)
    rows = [
        {"success": True, "time_to_upright": 2.0, "effort": 1.0, "fallbacks": 0},
        {"success": False, "time_to_upright": math.inf, "effort": 3.0, "fallbacks": 2},
    ]
    s = summarise(rows)
    assert s["success_rate"] == 0.5 and s["median_time_to_upright"] == 2.0 and s["fallbacks"] == 2


@pytest.mark.parametrize("method", SWINGUP_METHODS)
def test_one_swingup_episode_per_method(method):
    """The tiny tier of the benchmark: every method's model drives one pendulum episode to its end."""
    env = gym.make("tldr_gym/PendulumSwingup-v0", split="test")
    ctrl = swingup_controller(env, swingup_method_model(method, env))
    episode = run_swingup_episode(env, ctrl, seed=0)
    assert episode["steps"] == 1000 and not episode["diverged"] and math.isfinite(episode["effort"])
