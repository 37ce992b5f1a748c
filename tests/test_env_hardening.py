"""Extreme and malformed input: MuJoCo's instability warnings end the episode as diverged, bad
arguments raise naming themselves, the parameter-observing wrapper's space holds its
observations, and the rendered reference marker sits where the reference is."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from conftest import ALL_ENV_IDS

from tldr_gym.envs import ObserveParams, env_class
from tldr_gym.envs.tracking_env import INSTABILITY_WARNINGS, TrackingEnv

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")

PENDULUM, ACROBOT, ARM = "tldr_gym/Pendulum-v0", "tldr_gym/Acrobot-v0", "tldr_gym/TwoLinkArm-v0"

# Accepted (finite, positive) parameters on which MuJoCo reports an unstable step: with its
# autoreset on it would put the state back to rest and carry on, off the true model by ~1e12.
EXTREME = [
    (PENDULUM, {"damping": 1e12}),
    (PENDULUM, {"mass": 1e-12, "inertia": 1e-12}),
    (ACROBOT, {"damping2": 1e12}),
    (ARM, {"length1": 1e12}),
    (ARM, {"mass1": 1e-12, "inertia1": 1e-12, "mass2": 1e-12, "inertia2": 1e-12}),
]


@pytest.fixture
def mujoco_messages():
    """MuJoCo's warning messages during the test (instead of stdout and MUJOCO_LOG.TXT)."""
    messages: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(messages.append)
    yield messages
    mujoco.set_mju_user_warning(previous)


def warning_count(env: TrackingEnv) -> int:
    return int(sum(env.data.warning[w].number for w in INSTABILITY_WARNINGS))


@pytest.mark.parametrize("env_id, params", EXTREME, ids=[f"{e.split('/')[1]}-{sorted(p)[0]}" for e, p in EXTREME])
def test_step_that_mujoco_calls_unstable_ends_as_diverged(env_id, params, mujoco_messages):
    env = gym.make(env_id)
    obs, info = env.reset(seed=0, options={"params": params})
    u = env.unwrapped
    for _ in range(50):
        before = u.state
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs)) and np.isfinite(reward) and env.observation_space.contains(obs)
        if truncated:
            break
        # every step that is not flagged is the physics
        residual = u.true_features(info["model_input"]) @ info["true_weights"] - info["joint_torque"]
        assert np.abs(residual).max() < 1e-6 * max(1.0, np.abs(info["true_weights"]).max())
    assert truncated and info["diverged"] and not terminated
    assert warning_count(u) > 0 and any("unstable" in m or "singular" in m for m in mujoco_messages)
    # the last finite state is kept, not MuJoCo's state at rest
    np.testing.assert_array_equal(u.state[0], before[0])
    np.testing.assert_array_equal(u.state[1], before[1])


def test_every_unstable_step_is_flagged_not_only_the_first(mujoco_messages):
    # MuJoCo's autoreset zeroed its counters and counted 1 again at every reset: a second reset
    # looked like no change. The env turns autoreset off, so the counters only grow.
    env = env_class(PENDULUM)()
    assert env.model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_AUTORESET
    env.reset(seed=0, options={"params": {"damping": 1e12}})
    flags = [env.step(np.array([1.0]))[4]["diverged"] for _ in range(3)]
    assert flags == [True, True, True]
    assert warning_count(env) == 3


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_ordinary_episodes_raise_no_mujoco_warning(env_id, mujoco_messages):
    env = gym.make(env_id, split="ood")
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(300):
        *_, truncated, info = env.step(0.3 * rng.uniform(-1, 1) * env.action_space.high)
        assert not info["diverged"]
    assert warning_count(env.unwrapped) == 0 and not mujoco_messages


@pytest.mark.parametrize(
    "env_id, params, names",
    [
        (ARM, {"length1": 1e300}, ["length1"]),
        (ACROBOT, {"mass2": 1e200, "com2": 1e200, "length2": 1e200}, ["mass2", "com2"]),
        (PENDULUM, {"mass": 1e300, "com": 1e300, "length": 1e300}, ["mass", "com"]),
    ],
)
def test_parameters_whose_physics_overflow_are_out_of_range(env_id, params, names):
    match = r"parameter\(s\) " + r", ".join(f"'{n}' = [^,]+" for n in names) + r" out of range"
    with pytest.raises(ValueError, match=match):
        gym.make(env_id, params=params)
    env = gym.make(env_id)
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options={"params": params})
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.unwrapped.set_params(params)


def test_true_weights_that_overflow_with_gravity_are_out_of_range():
    with pytest.raises(ValueError, match=r"gravity = 1e\+300: the true weight\(s\) \['m_g_com'\] overflow"):
        gym.make(PENDULUM, gravity=1e300, params={"mass": 1e10})


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"params": "abc"}, r"params = 'abc' is invalid; it must be a mapping of parameter name -> real number"),
        ({"params": [("mass", 1.0)]}, r"params = \[\('mass', 1.0\)\] is invalid; it must be a mapping"),
        ({"params": {"mass": "1.0"}}, r"parameter 'mass' must be a real number, got '1.0'"),
        ({"params": {"mass": 1 + 2j}}, r"parameter 'mass' must be a real number"),
        ({"gravity": "9.8"}, r"gravity = '9.8' is invalid; it must be a real number, valid range is \[0, inf\)"),
        ({"gravity": True}, r"gravity = True is invalid"),
        ({"gravity": 9.8 + 0j}, r"gravity = \(9.8\+0j\) is invalid"),
        ({"gravity": -1.0}, r"gravity = -1.0 is invalid; it must be a real number, valid range is \[0, inf\)"),
        ({"gravity": float("nan")}, r"gravity = nan is invalid"),
        (
            {"max_velocity": "50"},
            r"max_velocity = '50' is invalid; it must be a real number, valid range is \(0, inf\)",
        ),
        ({"max_velocity": 0}, r"max_velocity = 0 is invalid"),
        (
            {"reference": {"amplitude": 1.0}},
            r"reference = \{'amplitude': 1.0\} is invalid; expected None, a family name",
        ),
    ],
)
def test_bad_constructor_arguments_name_the_argument_and_valid_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(PENDULUM, **kwargs)


def test_bad_parameter_mappings_at_reset_and_set_params_name_the_argument():
    env = gym.make(ARM)
    with pytest.raises(ValueError, match=r"options\[\"params\"\] = 'abc' is invalid; it must be a mapping"):
        env.reset(seed=0, options={"params": "abc"})
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"params = 3.0 is invalid; it must be a mapping"):
        env.unwrapped.set_params(3.0)


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_non_real_actions_are_refused(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    shape = env.action_space.shape
    for bad in (
        np.full(shape, 1 + 2j),
        np.full(shape, 1 + 0j),
        np.full(shape, True),
        np.full(shape, "1.0"),
        np.full(shape, None, dtype=object),
    ):
        with pytest.raises(ValueError, match="action must hold real finite numbers"):
            env.step(bad)


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_real_actions_of_any_real_dtype_act_alike(env_id):
    cls = env_class(env_id)
    action = np.ones(cls().action_space.shape)
    trajectories = []
    for a in (
        action,
        action.astype(np.float32),
        action.astype(np.int64),
        action.astype(np.uint8),
        action.astype(object),
        action.tolist(),
    ):
        env = cls()
        env.reset(seed=0)
        out = [env.step(a) for _ in range(5)]
        assert all(o[4]["applied_torque"].dtype == np.float64 for o in out)
        trajectories.append(np.array([o[0] for o in out]))
    for t in trajectories[1:]:
        np.testing.assert_array_equal(t, trajectories[0])


@pytest.mark.parametrize(
    "env_id, params",
    [
        (ARM, {"mass1": 10.0}),
        (PENDULUM, {"damping": 0.0, "mass": 50.0, "inertia": 5.0}),
        (ACROBOT, {"length1": 100.0, "com1": 0.01, "inertia2": 1e-4}),
    ],
)
def test_observe_params_space_contains_explicit_extreme_parameters(env_id, params):
    env = ObserveParams(gym.make(env_id, params=params))
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for _ in range(5):
        obs, *_ = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
    n = len(env.unwrapped.system.params_cls.names())
    assert np.all(env.observation_space.low[-n:] == 0) and np.all(np.isinf(env.observation_space.high[-n:]))


def chain_tip(env: TrackingEnv, q: np.ndarray) -> np.ndarray:
    """The end of the last link at joint angles ``q``, by MuJoCo's own kinematics on a scratch copy."""
    data = mujoco.MjData(env.model)
    data.qpos[:] = q
    mujoco.mj_kinematics(env.model, data)
    last = env.model.nbody - 1
    return data.xpos[last] + data.xmat[last].reshape(3, 3) @ np.array([0.0, 0.0, -env.links(env.params)[-1].length])


def assert_marker_at_reference(env: TrackingEnv, reference: np.ndarray) -> None:
    site = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_SITE, "target")
    q = env.data.qpos.copy()
    q[list(env.tracked_joints)] = reference[0]
    expected = chain_tip(env, q)
    np.testing.assert_allclose(env.data.site_xpos[site], expected, rtol=0, atol=1e-9)  # as rendered
    mujoco.mj_forward(env.model, env.data)
    np.testing.assert_allclose(env.data.site_xpos[site], expected, rtol=0, atol=1e-9)  # and as the model says
    # the chain is drawn at its current state, not at the one before the last step
    last = env.model.nbody - 1
    scratch = mujoco.MjData(env.model)
    scratch.qpos[:] = env.data.qpos
    mujoco.mj_kinematics(env.model, scratch)
    np.testing.assert_allclose(env.data.xpos[last], scratch.xpos[last], rtol=0, atol=1e-12)


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_rendered_marker_sits_at_the_reference_after_reset_steps_and_set_params(env_id):
    env = gym.make(env_id, render_mode="rgb_array", width=48, height=48)
    u = env.unwrapped
    for seed in (0, 1):  # the second reset must not show the first episode's marker
        _, info = env.reset(seed=seed)
        env.render()
        assert_marker_at_reference(u, info["reference"])
        for _ in range(3):
            *_, info = env.step(env.action_space.sample())
        env.render()
        assert_marker_at_reference(u, info["reference"])
    name = "length2" if u.n_dof == 2 else "length"
    u.set_params({name: 1.4})
    env.render()
    assert_marker_at_reference(u, info["reference"])
    env.close()


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_rendering_changes_no_trajectory(env_id):
    runs = []
    for render_mode in (None, "rgb_array"):
        env = gym.make(env_id, render_mode=render_mode, width=32, height=32)
        obs, _ = env.reset(seed=4)
        rng = np.random.default_rng(0)
        observations = [obs]
        for _ in range(30):
            env.render()
            observations.append(env.step(rng.uniform(-1, 1, env.action_space.shape) * env.action_space.high)[0])
        runs.append(np.array(observations))
        env.close()
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_joint_names_name_every_joint_and_are_documented(env_id):
    cls = env_class(env_id)
    env = cls()
    assert len(cls.joint_names) == env.n_dof and len(set(cls.joint_names)) == env.n_dof
    expected = ("pivot",) if env.n_dof == 1 else ("shoulder", "elbow")
    assert cls.joint_names == expected
    joints = cls.__doc__.split("## Joints")[1].split("##")[0]
    assert "joint_names = (" + ", ".join(f'"{n}"' for n in expected) in joints
