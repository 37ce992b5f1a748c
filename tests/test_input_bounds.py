"""Env input that used to slip through (issue 25, item 10): sensing and start levels past their
physical bounds, reset options that are no mapping, vector resets refused half-way, and
friction past explicit Euler's stability limit. Each is refused with a ValueError naming the
value and its valid range, before anything changes."""

import math
import re

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from conftest import ALL_ENV_IDS

from tldr_gym.envs.scenarios import FRICTION_VELOCITY, friction_limit, friction_torque
from tldr_gym.envs.simulation import mass_matrix

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")

PENDULUM, ACROBOT, ARM = "tldr_gym/Pendulum-v0", "tldr_gym/Acrobot-v0", "tldr_gym/TwoLinkArm-v0"
LIGHT_PENDULUM = {"mass": 0.5, "com": 0.2, "inertia": 0.015}  # the lightest corner of the ood box


def make_vec(env_id, n=2, **kwargs):
    return gym.make_vec(env_id, n, vectorization_mode="vector_entry_point", **kwargs)


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"sensing": "realistic", "angle_noise": 1e308}, r"angle_noise = 1e\+308 is invalid.*\[0, pi = 3.14159"),
        ({"sensing": "realistic", "angle_noise": 1e304}, r"angle_noise = 1e\+304 is invalid.*\[0, pi"),
        ({"sensing": "realistic", "angle_noise": 3.2}, r"angle_noise = 3.2 is invalid.*\[0, pi"),
        ({"sensing": "realistic", "velocity_noise": 1e308}, r"velocity_noise = 1e\+308 is invalid.*\[0, 1000.0\]"),
        ({"sensing": "realistic", "velocity_noise": 60.0}, r"velocity_noise = 60.0 is invalid.*max_velocity = 50.0"),
        (
            {"sensing": "realistic", "velocity_noise": 11.0, "max_velocity": 10.0},
            r"velocity_noise = 11.0 is invalid; valid range is \[0, max_velocity = 10.0\]",
        ),
        ({"sensing": "realistic", "torque_noise": 1.5}, r"torque_noise = 1.5 is invalid.*\[0, 1\]"),
        ({"start_noise": 1e308}, r"start_noise = 1e\+308 is invalid.*\[0, pi = 3.14159"),
        ({"start_noise": 3.2}, r"start_noise = 3.2 is invalid"),
    ],
)
def test_levels_past_their_bounds_are_refused_at_make(env_id, kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make(env_id, **kwargs)
    with pytest.raises(ValueError, match=message):
        make_vec(env_id, **kwargs)


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_levels_at_their_bounds_observe_finite_states(env_id):
    kwargs = dict(sensing="realistic", angle_noise=math.pi, velocity_noise=50.0, torque_noise=1.0, start_noise=math.pi)
    kwargs["torque_gain_error"] = 0.99
    for env in (gym.make(env_id, **kwargs), make_vec(env_id, **kwargs)):
        obs, _ = env.reset(seed=0)
        assert np.isfinite(obs).all()
        for _ in range(5):
            obs, *_ = env.step(np.zeros(env.action_space.shape))
            assert np.isfinite(obs).all()


@pytest.mark.parametrize("options", [5, "x", [("params", {})], 1.5])
def test_reset_options_that_are_no_mapping_are_refused(options):
    with pytest.raises(ValueError, match=re.escape(f"options = {options!r} is invalid; it must be None or a mapping")):
        gym.make(PENDULUM).reset(seed=0, options=options)
    envs = make_vec(PENDULUM)
    with pytest.raises(ValueError, match=r"it must be None or a mapping"):
        envs.reset(seed=0, options=options)


def twin_vector_envs(n=4, **kwargs):
    """Two equal vector envs after a seeded reset and three steps."""
    twins = [make_vec(ACROBOT, n, **kwargs) for _ in range(2)]
    for envs in twins:
        envs.reset(seed=0)
        for _ in range(3):
            envs.step(np.full((n, 1), 0.5))
    return twins


def assert_same_from_here(ours, theirs, steps=5):
    """The two vector envs step alike, bit for bit (same code, same inputs)."""
    for t in range(steps):
        a = np.full((ours.num_envs, 1), np.sin(t))
        got, want = ours.step(a), theirs.step(a)
        for x, y in zip(got[:4], want[:4]):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(got[4]["time"], want[4]["time"])
        np.testing.assert_array_equal(got[4]["true_weights"], want[4]["true_weights"])


@pytest.mark.parametrize(
    ("seed", "options", "message"),
    [
        # seed 3 gives sub-envs 0-2 a link 1 longer than 1 m and sub-env 3 a shorter one
        (3, {"params": {"com1": 1.0}}, r"sub-env 3: parameter 'com1' = 1.0 is invalid.*no sub-env was reset"),
        ([0, 1, -5, 3], None, r"seed\[2\] = -5 is invalid; valid values are None or an integer >= 0"),
        (-1, None, r"seed = -1 is invalid"),
        ([0, 1, 2, True], None, r"seed\[3\] = True is invalid"),
        (0, {"reset_mask": np.ones(4, dtype=bool), "speed": 1}, r"sub-env 0: unknown reset option\(s\) \['speed'\]"),
    ],
)
def test_a_refused_vector_reset_leaves_every_sub_env_as_it_was(seed, options, message):
    ours, theirs = twin_vector_envs()
    with pytest.raises(ValueError, match=message):
        ours.reset(seed=seed, options=options)
    np.testing.assert_array_equal(ours.unwrapped._steps, [3, 3, 3, 3])
    assert [env.np_random.bit_generator.state for env in ours.unwrapped.envs] == [
        env.np_random.bit_generator.state for env in theirs.unwrapped.envs
    ]
    assert_same_from_here(ours, theirs)
    # and the same reset with valid input still does what it did before
    np.testing.assert_array_equal(ours.reset(seed=7)[0], theirs.reset(seed=7)[0])


def test_a_vector_reset_past_the_friction_limit_is_refused_before_any_sub_env_resets():
    # sub-env 1's coefficient is drawn above the light pendulum's limit (about 1.7 N m), sub-env 0's below
    kwargs = dict(friction=(1.0, 2.4), params=LIGHT_PENDULUM)
    seeds = []
    single = gym.make(PENDULUM, **kwargs)
    for s in range(20):
        try:
            single.reset(seed=s)
            seeds.append((s, True))
        except ValueError:
            seeds.append((s, False))
    good = next(s for s, ok in seeds if ok)
    bad = next(s for s, ok in seeds if not ok)
    twins = [gym.make_vec(PENDULUM, 2, vectorization_mode="vector_entry_point", **kwargs) for _ in range(2)]
    for envs in twins:
        envs.reset(seed=[good, good])
        envs.step(np.zeros((2, 1)))
    ours, theirs = twins
    with pytest.raises(ValueError, match=r"sub-env 1: friction = \(1.0, 2.4\) is invalid"):
        ours.reset(seed=[good, bad])
    np.testing.assert_array_equal(ours.unwrapped._steps, [1, 1])
    for _ in range(3):
        got, want = ours.step(np.ones((2, 1))), theirs.step(np.ones((2, 1)))
        np.testing.assert_array_equal(got[0], want[0])


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_the_closed_form_inertia_matrix_is_mujocos(env_id):
    env = gym.make(env_id, split="ood").unwrapped
    rng = np.random.default_rng(0)
    for seed in range(3):
        env.reset(seed=seed)
        q = rng.uniform(-np.pi, np.pi, size=(4, env.n_dof))
        closed = mass_matrix(env.links(env.params), q)
        for qi, mi in zip(q, closed):
            env.data.qpos[:] = qi
            mujoco.mj_forward(env.model, env.data)
            full = np.zeros((env.n_dof, env.n_dof))
            mujoco.mj_fullM(env.model, env.data, full)
            # the same sums of products of O(1) numbers, in another order: a few ulp apart on any CPU
            np.testing.assert_allclose(mi, full, rtol=0, atol=1e-14)


@pytest.mark.parametrize(
    ("env_id", "params", "friction"),
    [
        (PENDULUM, LIGHT_PENDULUM, (10, 10)),
        (ACROBOT, {"mass2": 0.5, "com2": 0.2, "inertia2": 0.02}, (10, 10)),
        (ARM, {"mass1": 0.5, "com1": 0.2, "inertia1": 0.02, "mass2": 0.5, "com2": 0.2, "inertia2": 0.02}, (5, 5)),
    ],
)
def test_friction_past_the_euler_limit_is_refused_at_reset(env_id, params, friction):
    env = gym.make(env_id, friction=friction)
    with pytest.raises(
        ValueError, match=r"friction = .* is invalid for parameters .* valid range is every coefficient < "
    ):
        env.reset(seed=0, options={"params": params})
    with pytest.raises(ValueError, match=r"friction = .* is invalid"):
        gym.make(env_id, friction=friction, params=params).reset(seed=0)
    # the same episode without friction, or with the DEFAULT_FRICTION range, runs
    gym.make(env_id).reset(seed=0, options={"params": params})
    gym.make(env_id, friction=(0.1, 0.5)).reset(seed=0, options={"params": params})


def test_set_params_past_the_friction_limit_is_refused_and_changes_nothing():
    env = gym.make(PENDULUM, friction=(1.5, 1.5)).unwrapped
    env.reset(seed=0)
    before = env.params, env.state
    with pytest.raises(ValueError, match=r"friction = \(1.5, 1.5\) is invalid for parameters"):
        env.set_params(LIGHT_PENDULUM | {"inertia": 0.005})
    assert env.params == before[0]
    np.testing.assert_array_equal(env.state[0], before[1][0])


def light_pendulum_at(fraction):
    """A weightless (gravity 0), light pendulum and its friction limit; friction at ``fraction`` of it."""
    probe = gym.make(PENDULUM, gravity=0.0, params=LIGHT_PENDULUM).unwrapped
    probe.reset(seed=0)
    links = probe.links(probe.params)
    limit = friction_limit(mass_matrix(links, np.zeros((1, 1))), [links[0].damping], probe.dt)
    c = fraction * limit
    return gym.make(PENDULUM, gravity=0.0, params=LIGHT_PENDULUM, friction=(c, c)).unwrapped, limit


def test_the_friction_limit_is_where_explicit_euler_starts_to_chatter():
    env, limit = light_pendulum_at(0.95)
    assert 1.6 < limit < 1.8  # 0.25 (2 I / dt - b) with I = 0.015 + 0.5 * 0.2^2, b in the train range
    env.reset(seed=0)
    for _ in range(300):  # just below the limit: friction stops the free link
        *_, truncated, info = env.step(np.zeros(1))
        assert not truncated
    assert abs(env.state[1][0]) < 1e-9
    # just above it (the env refuses it; MuJoCo stepped by hand): the velocity keeps flipping sign
    # in a bounded cycle that no divergence test would flag
    model, data, coef = env.model, env.data, np.array([1.05 * limit])
    data.qvel[:] = 1.0
    signs = []
    for _ in range(300):
        data.qfrc_applied[:] = friction_torque(data.qvel, coef, FRICTION_VELOCITY)
        mujoco.mj_step(model, data)
        signs.append(np.sign(data.qvel[0]))
    assert 0.05 < abs(data.qvel[0]) < env.max_velocity
    assert all(a == -b for a, b in zip(signs[-50:], signs[-49:]))
