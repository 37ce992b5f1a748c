"""The swing-up envs: registration, start, observation, reward, success, and bad input."""

import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from tldr_gym.envs import SWINGUP_ENVS
from tldr_gym.envs.swingup import BALANCE_HEIGHT, GOAL_TOLERANCE, SwingupProgress

SWINGUP_IDS = tuple(SWINGUP_ENVS)


def _place(env, q, qd):
    base = env.unwrapped
    base.data.qpos[:], base.data.qvel[:] = q, qd
    mujoco.mj_forward(base.model, base.data)


@pytest.mark.parametrize("env_id", SWINGUP_IDS)
def test_gymnasium_checks_pass(env_id):
    with pytest.warns(UserWarning):  # Gymnasium's advice on unbounded and unnormalised boxes, nothing else
        check_env(gym.make(env_id).unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", SWINGUP_IDS)
def test_starts_hanging_at_rest_with_the_tracking_envs_parameters(env_id):
    env = gym.make(env_id, split="ood")
    obs, info = env.reset(seed=7)
    base = env.unwrapped
    n = base.n_dof
    assert obs.shape == (3 * n,) == env.observation_space.shape
    q, qd = base.state
    assert np.all(np.abs(q) <= base.start_noise) and np.all(qd == 0)
    np.testing.assert_array_equal(obs, np.concatenate([np.cos(q), np.sin(q), qd]))
    # the same seed draws the same parameters as the tracking env of the chain (same splits)
    tracking = gym.make(SWINGUP_ENVS[env_id].tracking_id, split="ood")
    assert tracking.reset(seed=7)[1]["params"] == info["params"]
    again = gym.make(env_id, split="ood").reset(seed=7)
    np.testing.assert_array_equal(again[0], obs)
    assert info["time_to_upright"] == math.inf and not info["balanced"] and not info["success"]


@pytest.mark.parametrize("env_id", SWINGUP_IDS)
def test_reward_is_the_pendulum_cost_to_upright(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    base = env.unwrapped
    action = 0.5 * env.action_space.high
    _, reward, terminated, truncated, info = env.step(action)
    q, qd = base.state
    error = (q - np.asarray(base.upright) + math.pi) % (2 * math.pi) - math.pi
    effort = np.sum((action / env.action_space.high) ** 2)
    # the same cost by another expression (NumPy's dot products against the env's scalar loop):
    # equal to a few thousand ulps of the ~10 summed, far below any change of the formula's terms
    assert reward == pytest.approx(-(error @ error + 0.1 * qd @ qd + 1e-3 * effort), rel=1e-9)
    assert not terminated and not truncated
    np.testing.assert_allclose(info["tracking_error"], error, rtol=0, atol=1e-12)


@pytest.mark.parametrize("env_id", SWINGUP_IDS)
def test_success_is_reaching_the_goal_and_staying_up(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    base = env.unwrapped
    zero = np.zeros(env.action_space.shape)
    _place(env, base.upright, np.zeros(base.n_dof))  # at the unstable equilibrium, at rest
    _, _, _, _, info = env.step(zero)
    assert info["time_to_upright"] == pytest.approx(base.dt) and info["balanced"] and info["success"]
    assert base.tip_height() == pytest.approx(base.reach(), rel=1e-9)
    _place(env, np.zeros(base.n_dof), np.zeros(base.n_dof))  # dropped to hanging: fell
    _, _, _, _, info = env.step(zero)
    assert not info["balanced"] and not info["success"] and info["time_to_upright"] == pytest.approx(base.dt)
    env.reset(seed=0)  # a new episode starts over
    _place(env, np.asarray(base.upright) + GOAL_TOLERANCE[0] * 2, np.zeros(base.n_dof))
    _, _, _, _, info = env.step(zero)
    assert info["time_to_upright"] == math.inf and not info["success"]


def test_progress_deadline_and_balance_region():
    p = SwingupProgress(swingup_time=8.0)
    p.update(9.0, at_goal=True, above=True)
    assert p.time_to_upright == 9.0 and not p.success  # reached after the deadline
    p = SwingupProgress(swingup_time=8.0)
    p.update(3.0, at_goal=False, above=True)
    assert p.info() == {"time_to_upright": math.inf, "balanced": False, "success": False}
    p.update(4.0, at_goal=True, above=True)
    p.update(4.5, at_goal=False, above=True)  # out of the goal tolerance but above the line: still up
    assert p.success
    p.update(5.0, at_goal=True, above=False)
    assert not p.success and p.info()["balanced"] is False
    assert 0 < BALANCE_HEIGHT < 1


@pytest.mark.parametrize("env_id", SWINGUP_IDS)
def test_realistic_sensing_and_vector_envs(env_id):
    env = gym.make(env_id, sensing="realistic")
    obs, info = env.reset(seed=3)
    n = env.unwrapped.n_dof
    assert obs.shape == (3 * n,) and "measured_q" in info
    np.testing.assert_array_equal(obs[:n], np.cos(info["measured_q"]))
    vec = gym.make_vec(env_id, num_envs=2)
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (2, 3 * n)
    obs, reward, *_ = vec.step(np.zeros((2,) + env.action_space.shape, dtype=np.float32))
    assert obs.shape == (2, 3 * n) and reward.shape == (2,)


@pytest.mark.parametrize("env_id", SWINGUP_IDS)
@pytest.mark.parametrize(
    ("kwargs", "named"),
    [
        ({"reference": "sinusoids"}, "reference"),
        ({"swingup_time": 0.0}, "swingup_time"),
        ({"swingup_time": 10.5}, "swingup_time"),
        ({"swingup_time": math.nan}, "swingup_time"),
        ({"swingup_time": "8"}, "swingup_time"),
        ({"split": "validation"}, "split"),
        ({"velocity_noise": -1.0, "sensing": "realistic"}, "velocity_noise"),
    ],
)
def test_bad_arguments_are_refused_by_name(env_id, kwargs, named):
    with pytest.raises(ValueError, match=named):
        gym.make(env_id, **kwargs)


@pytest.mark.parametrize("env_id", SWINGUP_IDS)
def test_bad_reset_options_and_early_calls_are_refused(env_id):
    env = gym.make(env_id)
    with pytest.raises(ValueError, match="options"):
        env.reset(seed=0, options=5)
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(seed=0, options={"reference": None})
    with pytest.raises(RuntimeError, match="call reset"):
        env.unwrapped.tip_height()


def test_pendulum_limit_is_below_every_training_gravity_torque():
    env = gym.make("tldr_gym/PendulumSwingup-v0")
    ranges = env.unwrapped.system.distribution.ranges
    lightest = ranges["mass"].low * env.unwrapped.gravity * ranges["com"].low
    assert env.action_space.high[0] < lightest  # it must pump energy
