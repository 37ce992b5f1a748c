"""Friction and disturbance scenarios: the torques are the documented laws and explain the dynamics exactly.

The friction torque and the seeded draws are compared bitwise (the env calls the same friction_torque on the
same inputs); the closed form against MuJoCo and the tabulated disturbance to the round-off stated there.
"""

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from conftest import ALL_ENV_IDS

from tldr_gym.envs import DEFAULT_DISTURBANCE, DEFAULT_FRICTION, friction_torque
from tldr_gym.envs.scenarios import DISTURBANCE_MAX_FREQUENCY, FRICTION_VELOCITY
from tldr_gym.envs.simulation import inverse_dynamics

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")


def transitions(env_id, n_steps, seed=0, **kwargs):
    """(state before, info) of each step under random torques."""
    env = gym.make(env_id, **kwargs)
    base = env.unwrapped
    _, reset_info = env.reset(seed=seed)
    limits = np.asarray(base.torque_limits)
    out = []
    for a in np.random.default_rng(seed).uniform(-0.4 * limits, 0.4 * limits, (n_steps, len(limits))):
        before = base.state
        info = env.step(a)[4]
        assert not info["diverged"]
        out.append((before, info))
    return base, reset_info, out


def test_friction_torque_is_the_smooth_coulomb_law():
    qd = np.array([-2.0, -0.1, 0.0, 0.1, 2.0])
    np.testing.assert_array_equal(friction_torque(qd, 0.4), -0.4 * np.tanh(qd / FRICTION_VELOCITY))
    # tanh(10 / 0.25) is 1 to within 1e-34: the law's saturation, exact in float64 up to an ulp
    np.testing.assert_allclose(friction_torque(np.array([10.0, -10.0]), [0.3, 0.5]), [-0.3, 0.5], atol=1e-12)
    assert friction_torque(0.0, 1.0) == 0.0
    np.testing.assert_array_equal(friction_torque(np.ones((4, 2)), np.array([1.0, 2.0]), v_s=1.0).shape, (4, 2))
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match=r"v_s = .* is invalid.*\(0, inf\)"):
            friction_torque(qd, 1.0, v_s=bad)


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_friction_is_applied_as_documented_and_explains_the_dynamics_exactly(env_id):
    base, reset_info, steps = transitions(env_id, 200, seed=4, friction=DEFAULT_FRICTION)
    coef = reset_info["friction"]
    assert coef.shape == (base.n_dof,) and np.all((DEFAULT_FRICTION[0] <= coef) & (coef <= DEFAULT_FRICTION[1]))
    scratch = mujoco.MjData(base.model)
    for (q0, qd0), info in steps:
        np.testing.assert_array_equal(info["friction"], coef)
        np.testing.assert_array_equal(info["friction_torque"], friction_torque(qd0, coef, FRICTION_VELOCITY))
        # the rigid-body torque of the logged transition = the actuators' + friction
        rigid = inverse_dynamics(base.model, scratch, q0, qd0, info["qacc"])
        # mj_inverse and the closed form vs MuJoCo's forward step, float64 on torques ~60 N m: round-off ~1e-13
        np.testing.assert_allclose(rigid, info["joint_torque"] + info["friction_torque"], atol=1e-8)
        # V* w* no longer equals the label joint_torque: it differs by exactly the friction torque
        predicted = base.true_features(info["model_input"]) @ info["true_weights"]
        np.testing.assert_allclose(predicted - info["joint_torque"], info["friction_torque"], atol=1e-8)
    assert max(np.abs(info["friction_torque"]).max() for _, info in steps) > 0.5 * coef.min()


def test_friction_coefficients_are_drawn_per_episode_and_per_joint_within_the_range():
    env = gym.make("tldr_gym/TwoLinkArm-v0", friction=(0.2, 0.3))
    coefs = np.array([env.reset(seed=s)[1]["friction"] for s in range(50)])
    assert np.all((coefs >= 0.2) & (coefs <= 0.3)) and len(np.unique(coefs)) == coefs.size
    again = np.array([env.reset(seed=s)[1]["friction"] for s in range(50)])
    np.testing.assert_array_equal(coefs, again)  # seeded
    upper = np.array([gym.make("tldr_gym/Pendulum-v0", friction=0.4).reset(seed=s)[1]["friction"] for s in range(200)])
    assert upper.min() < 0.05 and upper.max() <= 0.4  # a float is the upper bound: U(0, high)


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_disturbance_is_smooth_bounded_and_explains_the_dynamics_exactly(env_id):
    level = 0.1
    base, _, steps = transitions(env_id, 600, seed=5, disturbance=level, friction=0.3)
    limits = np.asarray(base.torque_limits)
    bound = base.disturbance_bounds
    np.testing.assert_array_equal(bound[list(base.system.actuated)], level * limits)
    d = np.array([info["disturbance_torque"] for _, info in steps])
    assert np.all(np.abs(d) <= bound + 1e-12) and np.abs(d).max() > 0.2 * bound.min()
    # smooth: below 1 Hz, the torque changes by at most 2 pi f_max dt |bound| per step
    assert np.all(np.abs(np.diff(d, axis=0)) <= 2 * np.pi * DISTURBANCE_MAX_FREQUENCY * base.dt * bound + 1e-12)
    t = np.arange(len(steps)) * base.dt
    # the env tabulates per block, its times k dt formed otherwise than arange * dt: ulps in t and the sines
    np.testing.assert_allclose(d, base.disturbance(t), atol=1e-12)
    for _, info in steps:
        predicted = base.true_features(info["model_input"]) @ info["true_weights"]
        expected = info["joint_torque"] + info["friction_torque"] + info["disturbance_torque"]
        np.testing.assert_allclose(predicted, expected, atol=1e-8)  # closed form vs MuJoCo, as above


def test_the_nominal_setting_of_the_scenarios_leaves_draws_and_ideal_steps_alone():
    """Friction and disturbance change the physics, not the episode's parameters, reference or start."""
    plain = gym.make("tldr_gym/Acrobot-v0")
    harder = gym.make("tldr_gym/Acrobot-v0", friction=0.5, disturbance=DEFAULT_DISTURBANCE)
    for seed in (0, None, None):
        obs, info = plain.reset(seed=seed)
        obs_h, info_h = harder.reset(seed=seed)
        np.testing.assert_array_equal(obs, obs_h)  # ideal sensing: the exact start state
        assert info["params"] == info_h["params"]
    a = np.array([1.0])
    assert not np.array_equal(plain.step(a)[0], harder.step(a)[0])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"friction": -0.1}, r"friction = -0.1 is invalid; valid values are None, a real number in \(0, inf\)"),
        ({"friction": 0}, r"friction = 0 is invalid"),
        ({"friction": (0.5, 0.2)}, r"friction = \(0.5, 0.2\) is invalid.*0 <= low <= high"),
        ({"friction": (0.1, 0.2, 0.3)}, r"friction = \(0.1, 0.2, 0.3\) is invalid"),
        ({"friction": "high"}, r"friction = 'high' is invalid"),
        ({"friction": float("inf")}, r"friction = inf is invalid"),
        ({"disturbance": 1.5}, r"disturbance = 1.5 is invalid; valid values are None or a real number in \(0, 1\]"),
        ({"disturbance": 0.0}, r"disturbance = 0.0 is invalid"),
        ({"disturbance": True}, r"disturbance = True is invalid"),
    ],
)
def test_bad_scenario_arguments_raise_naming_them(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make("tldr_gym/Pendulum-v0", **kwargs)
    with pytest.raises(ValueError, match=message):
        gym.make_vec("tldr_gym/Pendulum-v0", 2, vectorization_mode="vector_entry_point", **kwargs)
