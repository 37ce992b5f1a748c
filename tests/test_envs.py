"""Every registered env: the Gymnasium contract, determinism, exact ground truth, bad input.

Determinism, clones and copies are compared bitwise (same code path and inputs); the closed-form
model against MuJoCo to a tolerance stated at each comparison.
"""

import copy
import pickle

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from conftest import ALL_ENV_IDS
from gymnasium.utils.env_checker import check_env

from tldr_gym.envs import ObserveParams, ReferenceSpec, env_class, state_from_observation
from tldr_gym.envs.simulation import inverse_dynamics

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")


def rollout(env, seed, n_steps=50, action_seed=0):
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(action_seed)
    limits = np.asarray(env.unwrapped.torque_limits)
    observations, rewards = [obs], []
    for _ in range(n_steps):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-limits, limits))
        observations.append(obs)
        rewards.append(reward)
    return info["params"], np.array(observations), np.array(rewards)


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_check_env_passes(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env.close()


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_same_seed_same_parameters_and_trajectory(env_id):
    a = rollout(gym.make(env_id, split="ood"), seed=11)
    b = rollout(gym.make(env_id, split="ood"), seed=11)
    assert a[0] == b[0]
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(a[2], b[2])


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_consecutive_resets_draw_new_parameters(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    drawn = [env.unwrapped.params] + [env.reset()[1]["params"] for _ in range(4)]
    assert len(set(drawn)) == len(drawn)


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
@pytest.mark.parametrize("clone", [pickle.loads, copy.deepcopy], ids=["pickle", "deepcopy"])
def test_round_trip_with_non_default_arguments_behaves_identically(env_id, clone):
    kwargs = dict(split="ood", gravity=5.0, max_velocity=30.0, reference=ReferenceSpec(amplitude=0.3, n_components=2))
    env = env_class(env_id)(**kwargs)
    env.reset(seed=5)
    for _ in range(10):
        env.step(env.action_space.sample())
    twin = clone(pickle.dumps(env)) if clone is pickle.loads else clone(env)
    assert (twin.split, twin.gravity, twin.max_velocity, twin.reference_spec) == ("ood", 5.0, 30.0, kwargs["reference"])
    actions = np.random.default_rng(0).uniform(-1, 1, (20,) + env.action_space.shape)
    for a in actions:
        o1, r1, *_ = env.step(a)
        o2, r2, *_ = twin.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2
    np.testing.assert_array_equal(env.reset(seed=9)[0], twin.reset(seed=9)[0])


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_observations_do_not_share_memory(env_id):
    env = gym.make(env_id)
    o1, _ = env.reset(seed=0)
    o2, *_ = env.step(env.action_space.sample())
    assert not np.shares_memory(o1, o2)


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_true_model_equals_mj_inverse_on_random_states(env_id):
    env = gym.make(env_id, split="ood").unwrapped
    env.reset(seed=1)
    scratch = mujoco.MjData(env.model)
    rng = np.random.default_rng(0)
    for _ in range(50):
        q, qd, qdd = rng.uniform(-np.pi, np.pi, env.n_dof), rng.normal(0, 3, env.n_dof), rng.normal(0, 10, env.n_dof)
        expected = inverse_dynamics(env.model, scratch, q, qd, qdd)
        x = env.system.inputs(q, qd, qdd)
        # closed form vs mj_inverse, float64 on torques up to ~40 N m: measured 1.4e-14, 1e-9 has margin
        np.testing.assert_allclose(env.true_features(x) @ env.true_weights, expected, atol=1e-9)


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
@pytest.mark.parametrize("split", ["train", "ood"])
def test_true_model_explains_every_simulated_step(env_id, split):
    env = gym.make(env_id, split=split)
    env.reset(seed=2)
    u = env.unwrapped
    obs_prev = None
    for _ in range(200):
        obs, _, _, _, info = env.step(env.action_space.sample())
        x = info["model_input"]
        # closed form on MuJoCo's qacc vs the applied joint torque (up to ~60 N m): measured 4e-13 (~1e-14
        # relative, the forward solve's round-off), atol 1e-8 has margin on any CPU
        np.testing.assert_allclose(u.true_features(x) @ info["true_weights"], info["joint_torque"], atol=1e-8)
        q, qd = state_from_observation(obs, u.n_dof)
        if obs_prev is not None:
            # bitwise: the model input's velocity is the previous observation's, copied
            np.testing.assert_array_equal(x[2 * u.n_dof : 3 * u.n_dof], obs_prev[2 * u.n_dof : 3 * u.n_dof])
        np.testing.assert_array_equal(qd, u.state[1])  # bitwise: the observation copies the state
        obs_prev = obs


def test_acrobot_accelerations_match_gymnasium_book_equations():
    from gymnasium.envs.classic_control.acrobot import AcrobotEnv as GymAcrobot

    gym_acrobot = GymAcrobot()
    params = dict(
        mass1=1.1,
        mass2=0.9,
        length1=1.05,
        length2=0.95,
        com1=0.45,
        com2=0.4,
        inertia1=0.08,
        inertia2=0.08,
        damping1=0.0,
        damping2=0.0,
    )
    gym_acrobot.LINK_MASS_1, gym_acrobot.LINK_MASS_2 = params["mass1"], params["mass2"]
    gym_acrobot.LINK_LENGTH_1 = params["length1"]
    gym_acrobot.LINK_COM_POS_1, gym_acrobot.LINK_COM_POS_2 = params["com1"], params["com2"]
    gym_acrobot.LINK_MOI = params["inertia1"]
    env = gym.make("tldr_gym/Acrobot-v0", gravity=9.8)
    env.reset(seed=0, options={"params": params})
    rng = np.random.default_rng(0)
    for _ in range(100):
        q, qd = env.unwrapped.state
        torque = rng.uniform(-5, 5)
        _, _, _, truncated, info = env.step(np.array([torque]))
        assert not truncated
        *_, dd1, dd2, _ = gym_acrobot._dsdt(np.array([*q, *qd, torque]))
        # Gymnasium's book equations in Python floats vs MuJoCo's forward dynamics, both float64:
        # round-off ~1e-14 on accelerations ~10 rad/s^2, so 1e-8 has margin on any CPU
        np.testing.assert_allclose(info["qacc"], [dd1, dd2], rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_reset_options_set_parameters_and_fill_the_rest(env_id):
    env = gym.make(env_id, split="test")
    names = env.unwrapped.system.params_cls.names()
    _, info = env.reset(seed=0, options={"params": {names[0]: 0.9}})
    assert getattr(info["params"], names[0]) == 0.9
    assert env.unwrapped.model.body_mass[1] == 0.9
    env2 = gym.make(env_id, params={names[0]: 0.95})
    assert getattr(env2.reset(seed=0)[1]["params"], names[0]) == 0.95


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_bad_actions_raise_and_large_ones_are_clipped(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    shape = env.action_space.shape
    for bad in (np.full(shape, np.nan), np.full(shape, np.inf)):
        with pytest.raises(ValueError, match="action must be finite"):
            env.step(bad)
    with pytest.raises(ValueError, match=r"action must have shape \(\d,\), got shape \(5,\)"):
        env.step(np.zeros(5))
    limits = np.asarray(env.unwrapped.torque_limits)
    _, _, _, _, info = env.step(np.full(shape, 1e6))
    np.testing.assert_array_equal(info["applied_torque"], limits)  # bitwise: clipping returns the limits


@pytest.mark.parametrize(
    "override, match",
    [
        ({"mass": -1.0}, r"'mass' = -1.0 is invalid; valid range is \(0, inf\)"),
        ({"com": 5.0}, r"'com' = 5.0 is invalid.*valid range is \(0, length="),
        ({"volume": 1.0}, r"unknown parameter name\(s\) \['volume'\]"),
    ],
)
def test_invalid_parameters_raise_naming_the_parameter(override, match):
    env = gym.make("tldr_gym/Pendulum-v0")
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options={"params": override})
    with pytest.raises(ValueError, match=match):
        gym.make("tldr_gym/Pendulum-v0", params=override)


def test_unknown_reset_option_and_split_raise():
    env = gym.make("tldr_gym/TwoLinkArm-v0")
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['parms'\]"):
        env.reset(seed=0, options={"parms": {}})
    with pytest.raises(ValueError, match="valid splits are train, test, ood"):
        gym.make("tldr_gym/TwoLinkArm-v0", split="eval")
    with pytest.raises(ValueError, match="valid envs are"):
        env_class("tldr_gym/CartPole-v0")


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_divergence_truncates_without_nan(env_id):
    env = gym.make(env_id, max_velocity=3.0)
    env.reset(seed=0)
    limits = np.asarray(env.unwrapped.torque_limits)
    for _ in range(500):
        obs, reward, terminated, truncated, info = env.step(limits)
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
        if truncated:
            break
    assert truncated and info["diverged"] and not terminated
    assert np.abs(env.unwrapped.state[1]).max() <= 3.0


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_parameters_hidden_by_default_and_shown_by_wrapper(env_id):
    env = gym.make(env_id)
    obs, info = env.reset(seed=3)
    wrapped = ObserveParams(gym.make(env_id))
    obs_w, _ = wrapped.reset(seed=3)
    n = len(info["params"].as_vector())
    assert obs_w.shape == (obs.shape[0] + n,) and wrapped.observation_space.contains(obs_w)
    np.testing.assert_array_equal(obs_w[:-n], obs)
    np.testing.assert_array_equal(obs_w[-n:], info["params"].as_vector())


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_make_vec_sync(env_id):
    envs = gym.make_vec(env_id, 3, vectorization_mode="sync")
    obs, info = envs.reset(seed=0)
    assert obs.shape == (3,) + envs.single_observation_space.shape
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    assert reward.shape == (3,) and "qacc" in info
    assert len({p for p in info["params"]}) == 3
    envs.close()


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_render_rgb_array_headless(env_id):
    env = gym.make(env_id, render_mode="rgb_array", width=96, height=64)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (64, 96, 3) and frame.dtype == np.uint8 and frame.std() > 1
    env.close()
    env.close()


def test_info_reports_ground_truth():
    env = gym.make("tldr_gym/TwoLinkArm-v0")
    _, info = env.reset(seed=0)
    assert {"params", "true_weights", "reference"} <= set(info)
    _, _, _, _, info = env.step(np.zeros(2))
    assert {"params", "true_weights", "qacc", "applied_torque", "reference", "diverged"} <= set(info)
    # bitwise: the same system.weights on the same params
    np.testing.assert_array_equal(info["true_weights"], env.unwrapped.system.weights(info["params"]))
    assert info["reference"].shape == (3, 2)


def test_set_params_mid_episode_keeps_state_and_matches_fresh_reset():
    env = gym.make("tldr_gym/TwoLinkArm-v0")
    env.reset(seed=0)
    for _ in range(20):
        env.step(np.array([3.0, -1.0]))
    u = env.unwrapped
    q, qd = u.state
    new = u.set_params({"mass2": 1.8})
    assert new.mass2 == 1.8 and u.params == new
    np.testing.assert_array_equal(u.state[0], q)
    np.testing.assert_array_equal(u.state[1], qd)
    _, _, _, _, info = env.step(np.array([3.0, -1.0]))
    assert info["params"].mass2 == 1.8
    np.testing.assert_allclose(  # closed form vs MuJoCo as in test_true_model_explains_every_simulated_step
        u.true_features(info["model_input"]) @ info["true_weights"], info["joint_torque"], atol=1e-8
    )
    fresh = mujoco.MjModel.from_xml_string(u.xml(new))
    # the in-place update vs a fresh compile: the same masses summed, at most in another order (rtol 1e-7)
    np.testing.assert_allclose(u.model.body_subtreemass, fresh.body_subtreemass)
    with pytest.raises(ValueError, match="'mass2' = -1.0 is invalid"):
        u.set_params({"mass2": -1.0})
