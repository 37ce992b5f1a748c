"""The per-episode parameter update against a fresh compile, and exact computed-torque tracking."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from conftest import ALL_ENV_IDS

from tldr_gym.envs import state_from_observation, wrap_angle

VISUAL_ONLY = ("cam_", "light_", "site_", "stat_", "vis_")


def float_fields(model):
    for name in dir(model):
        if name.startswith("_") or name.startswith(VISUAL_ONLY):
            continue
        value = getattr(model, name)
        if isinstance(value, np.ndarray) and value.dtype == np.float64:
            yield name, value


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
@pytest.mark.parametrize("split", ["train", "ood"])
def test_updated_model_equals_fresh_compile(env_id, split):
    env = gym.make(env_id, split=split).unwrapped
    rng = np.random.default_rng(0)
    for seed in range(3):
        env.reset(seed=seed)
        fresh = mujoco.MjModel.from_xml_string(env.xml(env.params))
        mismatched = {
            name: float(np.abs(value - getattr(fresh, name)).max())
            for name, value in float_fields(env.model)
            if value.shape == getattr(fresh, name).shape and not np.allclose(value, getattr(fresh, name), atol=1e-12)
        }
        assert not mismatched, mismatched
        # ... and both simulate the same motion
        data = mujoco.MjData(fresh)
        data.qpos[:], data.qvel[:] = env.state
        for _ in range(300):
            action = rng.uniform(-1, 1, env.action_space.shape) * np.asarray(env.torque_limits) * 0.3
            env.step(action)
            data.ctrl[:] = action
            mujoco.mj_step(fresh, data)
        # the same MuJoCo step on models equal here bitwise (measured 0, and qpos 0); the tolerances admit
        # a compile that sums in another order (~1e-16) grown over this 300-step open-loop horizon
        np.testing.assert_allclose(env.state[0], data.qpos, atol=1e-10)


def computed_torque_rmse(env_id, seed, split, kp=100.0, kd=20.0):
    env = gym.make(env_id, split=split)
    obs, info = env.reset(seed=seed)
    u = env.unwrapped
    system, params, tracked = u.system, info["params"], list(u.tracked_joints)
    errors = []
    for _ in range(1000):
        q, qd = state_from_observation(obs, u.n_dof)
        ref = obs[3 * u.n_dof :].reshape(3, -1)
        # semi-implicit Euler's velocity state lags half a step: compare it with qd_ref(t - dt/2)
        qd_ref = ref[1] - 0.5 * u.dt * ref[2]
        qdd = ref[2] + kd * (qd_ref - qd[tracked]) + kp * wrap_angle(ref[0] - q[tracked])
        tau = system.inverse_dynamics(params, q, qd, qdd)
        obs, _, terminated, truncated, info = env.step(tau[list(system.actuated)])
        assert not (terminated or info["diverged"])
        # bitwise: an unsaturated action is applied as given
        np.testing.assert_array_equal(info["applied_torque"], tau[list(system.actuated)])
        errors.append(info["tracking_error"])
    errors = np.array(errors)
    return np.sqrt(np.mean(errors[200:] ** 2)), np.sqrt(np.mean(errors**2))


@pytest.mark.parametrize("env_id", ["tldr_gym/Pendulum-v0", "tldr_gym/TwoLinkArm-v0"])
@pytest.mark.parametrize("split", ["test", "ood"])
def test_computed_torque_with_true_model_tracks_exactly(env_id, split):
    for seed in range(3):
        settled, overall = computed_torque_rmse(env_id, seed, split)
        assert settled < 1e-4, (seed, settled)
        assert overall < 1e-2, (seed, overall)
