"""The vector env: bit-for-bit the single envs, Gymnasium's autoreset and info batching, bad input.

Every comparison of the vector env with the single envs is bitwise by design: the same operations on the
same inputs (MuJoCo's step per sub-env, and NumPy's sin, cos, remainder and square equal to Python's, which
test_numpy_arithmetic_is_pythons_on_this_platform checks, so a platform where they differ fails there by name).
"""

import copy
import dataclasses
import math
import pickle

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from conftest import ALL_ENV_IDS
from gymnasium.vector import AutoresetMode

from tldr_gym.envs import ENVS, ReferenceSpec, TrackingEnvSpec, env_spec
from tldr_gym.envs.tracking_env import REFERENCE_BLOCK
from tldr_gym.envs.vector import TrackingVectorEnv

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")

SPLITS = ("train", "test", "ood")
STEP_KEYS = ("params", "true_weights", "reference", "time", "diverged", "qacc", "applied_torque")
STEP_KEYS += ("joint_torque", "model_input", "tracking_error")


def make_vec(env_id, n, **kwargs):
    return gym.make_vec(env_id, n, vectorization_mode="vector_entry_point", **kwargs)


def make_sync(env_id, n, autoreset_mode=AutoresetMode.NEXT_STEP, **kwargs):
    return gym.make_vec(
        env_id, n, vectorization_mode="sync", vector_kwargs={"autoreset_mode": autoreset_mode}, **kwargs
    )


def action_batches(env_id, n, n_steps, seed=0, scale=1.5):
    """Random torques up to ``scale`` x the limits (so some are clipped), alternately float64 and float32."""
    limits = np.asarray(env_spec(env_id).torque_limits)
    batches = np.random.default_rng(seed).uniform(-scale * limits, scale * limits, (n_steps, n, len(limits)))
    return [a.astype(np.float32) if t % 2 else a for t, a in enumerate(batches)]


def assert_same(a, b, where=""):
    """Equal to the last bit, of the same type, dtype and shape; dicts and object arrays element-wise."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), f"{where}: keys {sorted(a)} != {sorted(b)}"
        for key in a:
            assert_same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and (a.dtype, a.shape) == (b.dtype, b.shape), f"{where}: {a!r} != {b!r}"
        if a.dtype == object:
            for i, (x, y) in enumerate(zip(a, b)):
                assert_same(x, y, f"{where}[{i}]")
        else:
            assert np.array_equal(a, b), f"{where}: {a!r} != {b!r}"
    elif isinstance(a, (tuple, list)):
        assert type(a) is type(b) and len(a) == len(b), f"{where}: {a!r} != {b!r}"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    else:
        assert type(a) is type(b) and a == b, f"{where}: {a!r} != {b!r}"


def row(info, key, i):
    """Sub-env ``i``'s value of ``info[key]`` as the single env reports it (NumPy scalars as Python's)."""
    value = info[key][i]
    return value.item() if isinstance(value, np.generic) else value


def test_numpy_arithmetic_is_pythons_on_this_platform():
    """The vector env's NumPy calls give the single env's Python results (what bit-equality rests on)."""
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-4, 4, 50_000), rng.uniform(-1e3, 1e3, 5_000), [0.0, -0.0, math.pi, -math.pi]])
    assert np.array_equal(np.sin(x), [math.sin(v) for v in x])
    assert np.array_equal(np.cos(x), [math.cos(v) for v in x])
    wrapped = np.remainder(x + math.pi, 2 * math.pi) - math.pi
    assert np.array_equal(wrapped, [(v + math.pi) % (2 * math.pi) - math.pi for v in x])
    u = np.concatenate([rng.uniform(-1, 1, 50_000), [0.0, -0.0, 1.0, -1.0]])
    assert np.array_equal(np.float_power(u, 2.0), [v**2 for v in u.tolist()])


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_make_vec_builds_one_vector_env_with_gymnasiums_attributes(env_id):
    envs = make_vec(env_id, 4)
    single = gym.make(env_id)
    assert isinstance(envs, TrackingVectorEnv) and envs.env_cls is ENVS[env_id].env_cls
    assert envs.num_envs == 4 and envs.spec.id == env_id and envs.max_episode_steps == 1000
    assert isinstance(gym.make_vec(env_id, 2), TrackingVectorEnv)  # Gymnasium's default with a vector_entry_point
    assert envs.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert envs.single_observation_space == single.observation_space
    assert envs.single_action_space == single.action_space
    assert envs.observation_space.shape == (4,) + single.observation_space.shape
    assert envs.action_space.shape == (4,) + single.action_space.shape
    assert len({id(env.model) for env in envs.envs}) == len({id(env.data) for env in envs.envs}) == 4
    obs, info = envs.reset(seed=0)
    assert envs.observation_space.contains(obs)
    assert len(set(info["params"])) == 4 and info["params"].dtype == object
    envs.close()
    envs.close()


@pytest.mark.parametrize("split", SPLITS)
@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_each_sub_env_is_the_single_env_bit_for_bit_through_the_time_limit(env_id, split):
    n, seed = 3, 40
    envs = make_vec(env_id, n, split=split)
    singles = [gym.make(env_id, split=split) for _ in range(n)]
    obs, info = envs.reset(seed=seed)
    for i, env in enumerate(singles):
        obs_i, info_i = env.reset(seed=seed + i)
        assert_same(obs[i], obs_i, f"reset obs {i}")
        for key in info_i:
            assert_same(row(info, key, i), info_i[key], f"reset info {i}")
    for t, actions in enumerate(action_batches(env_id, n, 1000, seed=1)):
        obs, rewards, terminated, truncated, info = envs.step(actions)
        for i, env in enumerate(singles):
            obs_i, reward_i, terminated_i, truncated_i, info_i = env.step(actions[i])
            where = f"step {t + 1}, sub-env {i}"
            assert_same(obs[i], obs_i, f"{where} obs")
            assert (rewards[i], terminated[i], truncated[i]) == (reward_i, terminated_i, truncated_i), where
            assert sorted(info_i) == sorted(STEP_KEYS)
            for key in STEP_KEYS:
                assert info[f"_{key}"][i]
                assert_same(row(info, key, i), info_i[key], f"{where} {key}")
        assert not np.isnan(obs).any()
    assert truncated.all() and not info["diverged"].any()  # the TimeLimit of gym.make, at step 1000


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_seed_list_and_constructor_arguments_reach_every_sub_env(env_id):
    kwargs = dict(split="ood", gravity=5.0, max_velocity=30.0, reference=ReferenceSpec(amplitude=0.3, n_components=2))
    name = env_spec(env_id).system.params_cls.names()[0]
    kwargs["params"] = {name: 1.3}
    seeds = [7, 100, 3]
    envs = make_vec(env_id, 3, **kwargs)
    singles = [gym.make(env_id, **kwargs) for _ in seeds]
    obs, info = envs.reset(seed=seeds)
    for i, (env, s) in enumerate(zip(singles, seeds)):
        assert_same(obs[i], env.reset(seed=s)[0])
        assert getattr(info["params"][i], name) == 1.3
    for actions in action_batches(env_id, 3, 30):
        obs, rewards, *_ = envs.step(actions)
        for i, env in enumerate(singles):
            obs_i, reward_i, *_ = env.step(actions[i])
            assert_same(obs[i], obs_i)
            assert rewards[i] == reward_i


def run_both(env_id, n, seed, actions, mode, events=None, **kwargs):
    """Step the vector env and SyncVectorEnv over gym.make envs side by side; assert every step equal."""
    ours = make_vec(env_id, n, autoreset_mode=mode, **kwargs)
    theirs = make_sync(env_id, n, autoreset_mode=mode, **kwargs)
    assert_same(ours.reset(seed=seed), theirs.reset(seed=seed), "reset")
    ended = []
    for t, a in enumerate(actions):
        if events and t in events:
            events[t](ours, theirs)
        step_ours, step_theirs = ours.step(a), theirs.step(a)
        assert_same(step_ours, step_theirs, f"step {t + 1}")
        ended.append(step_ours[2] | step_ours[3])
        if mode is AutoresetMode.DISABLED and ended[-1].any():
            options = {"reset_mask": ended[-1].copy()}
            assert_same(ours.reset(options=dict(options)), theirs.reset(options=dict(options)), f"reset {t + 1}")
    return np.array(ended)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_autoreset_and_info_batching_equal_sync_vector_env(env_id, mode):
    """Through episodes that end at different steps (divergence at max_velocity = 6) and at the time
    limit, with resets from each sub-env's own generator: everything SyncVectorEnv returns, bit for bit."""
    n = 4
    ended = run_both(env_id, n, 11, action_batches(env_id, n, 2100, seed=2), mode, max_velocity=6.0)
    assert ended.sum() >= 2 * n  # every sub-env ended at least twice
    assert len({tuple(np.flatnonzero(row)) for row in ended if row.any()}) > 1  # not all at once


def test_a_diverging_sub_env_truncates_alone_and_keeps_its_last_finite_state():
    env_id, n = "tldr_gym/TwoLinkArm-v0", 3
    envs = make_vec(env_id, n)
    envs.reset(seed=0)
    actions = action_batches(env_id, n, 10, scale=0.5)
    for a in actions[:5]:
        before, *_ = envs.step(a)
    envs.set_params({"damping1": 1e12}, indices=[1])  # MuJoCo warns of a bad acceleration at the next step
    obs, rewards, terminated, truncated, info = envs.step(actions[5])
    assert truncated.tolist() == [False, True, False] and info["diverged"].tolist() == [False, True, False]
    assert not terminated.any() and np.isfinite(obs).all()
    n_dof = envs.envs[0].n_dof
    np.testing.assert_array_equal(obs[1, : 3 * n_dof], before[1, : 3 * n_dof])
    obs, rewards, terminated, truncated, info = envs.step(actions[6])  # sub-env 1 resets, the others go on
    assert rewards[1] == 0.0 and info["_qacc"].tolist() == [True, False, True] and info["time"].tolist()[1] == 0.0
    assert info["time"][0] == info["time"][2] == pytest.approx(0.07)  # 7 dt: ulps off the decimal 0.07


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_set_params_and_a_divergence_mid_episode_equal_sync_vector_env(mode):
    env_id, n = "tldr_gym/Acrobot-v0", 3

    def payload(ours, theirs):
        params = dataclasses.replace(ours.get_attr("params")[2], mass2=1.5)
        assert ours.set_params(params, indices=[2]) == [params]
        theirs.envs[2].unwrapped.set_params(params)

    def blow_up(ours, theirs):
        ours.set_params({"damping2": 1e12}, indices=[0])
        theirs.envs[0].unwrapped.set_params({"damping2": 1e12})

    run_both(env_id, n, 3, action_batches(env_id, n, 60), mode, events={20: payload, 40: blow_up})


def test_reset_mask_resets_only_the_masked_sub_envs_as_sync_vector_env():
    env_id, n = "tldr_gym/Pendulum-v0", 3
    ours, theirs = make_vec(env_id, n), make_sync(env_id, n)
    assert_same(ours.reset(seed=1), theirs.reset(seed=1))
    for a in action_batches(env_id, n, 5):
        ours.step(a), theirs.step(a)
    mask = np.array([False, True, False])
    options = {"reset_mask": mask, "params": {"mass": 0.9}}
    assert_same(ours.reset(seed=50, options=options), theirs.reset(seed=50, options=dict(options)))
    assert "reset_mask" in options  # not consumed from the caller's dict
    for a in action_batches(env_id, n, 5, seed=3):
        assert_same(ours.step(a), theirs.step(a))


def test_bad_actions_raise_naming_the_sub_env_or_the_shape_and_step_nothing():
    env_id, n = "tldr_gym/TwoLinkArm-v0", 3
    envs, twin = make_vec(env_id, n), make_vec(env_id, n)
    envs.reset(seed=4), twin.reset(seed=4)
    good = np.zeros((n, 2))
    for bad, message in [
        (np.array([[0.0, 0.0], [1.0, np.nan], [0.0, 0.0]]), r"sub-env 1 must be finite.*actions\[1\] = \[1.0, nan\]"),
        (np.array([[0.0, 0.0], [0.0, 0.0], [np.inf, 0.0]]), r"sub-env 2 must be finite"),
        (np.zeros((n, 3)), r"shape \(num_envs, n_actions\) = \(3, 2\), got shape \(3, 3\)"),
        (np.zeros(2), r"= \(3, 2\), got shape \(2,\)"),
        (np.zeros((n, 2), dtype=bool), "real finite numbers"),
        (np.zeros((n, 2), dtype=complex), "real finite numbers"),
        (np.full((n, 2), "1.0"), "real finite numbers"),
    ]:
        with pytest.raises(ValueError, match=message):
            envs.step(bad)
    assert_same(envs.step(good), twin.step(good))  # the refused batches stepped nothing
    assert_same(envs.step(np.zeros((n, 2), dtype=np.int64)), twin.step(good))
    assert_same(envs.step(np.zeros((n, 2), dtype=object)), twin.step(good))


def test_an_autoresetting_sub_env_ignores_its_action_as_in_sync_vector_env():
    env_id, n = "tldr_gym/Pendulum-v0", 2
    ours, theirs = make_vec(env_id, n, max_episode_steps=3), make_sync(env_id, n, max_episode_steps=3)
    assert_same(ours.reset(seed=0), theirs.reset(seed=0))
    for _ in range(3):
        assert_same(ours.step(np.ones((n, 1))), theirs.step(np.ones((n, 1))))
    assert_same(ours.step(np.full((n, 1), np.nan)), theirs.step(np.full((n, 1), np.nan)))


def test_wrong_use_raises_clear_errors():
    env_id = "tldr_gym/Pendulum-v0"
    with pytest.raises(RuntimeError, match="reset"):
        make_vec(env_id, 2).step(np.zeros((2, 1)))
    for kwargs, message in [
        ({"num_envs": 0}, r"num_envs = 0 .*\[1, inf\)"),
        ({"num_envs": 2, "autoreset_mode": "Sometimes"}, r"autoreset_mode = 'Sometimes' .*NextStep"),
        ({"num_envs": 2, "max_episode_steps": 0}, r"max_episode_steps = 0 .*\[1, inf\) or None"),
        ({"num_envs": 2, "n_threads": 1.5}, r"n_threads = 1.5"),
        ({"num_envs": 2, "max_velocity": -1.0}, r"max_velocity = -1.0"),
        ({"num_envs": 2, "split": "validation"}, r"validation"),
    ]:
        with pytest.raises(ValueError, match=message):
            gym.make_vec(env_id, vectorization_mode="vector_entry_point", **kwargs)
    with pytest.raises(TypeError, match="max_velocty"):
        make_vec(env_id, 2, max_velocty=3.0)
    with pytest.raises(ValueError, match="is invalid; it must be a TrackingEnv subclass"):
        TrackingVectorEnv(2)
    envs = make_vec(env_id, 3)
    for seed in ([1, 2], "7", 1.5):
        with pytest.raises(ValueError, match=r"seed = .* sequence of 3"):
            envs.reset(seed=seed)
    with pytest.raises(ValueError, match="must select every sub-env at the first reset"):
        envs.reset(options={"reset_mask": np.array([True, False, False])})
    envs.reset(seed=0)
    for mask in (np.array([1, 0, 0]), np.zeros(3, dtype=bool), np.ones(2, dtype=bool), [True, True, True]):
        with pytest.raises(ValueError, match=r'options\["reset_mask"\] = .* shape \(3,\)'):
            envs.reset(options={"reset_mask": mask})
    with pytest.raises(ValueError, match="sub-env index 3 is invalid; valid range is \\[0, 2\\]"):
        envs.set_params({"mass": 1.0}, indices=[3])
    with pytest.raises(ValueError, match="own step"):
        envs.call("step", np.zeros(1))
    disabled = make_vec(env_id, 2, autoreset_mode=AutoresetMode.DISABLED, max_episode_steps=2)
    disabled.reset(seed=0)
    disabled.step(np.zeros((2, 1))), disabled.step(np.zeros((2, 1)))
    with pytest.raises(RuntimeError, match=r"sub-env\(s\) \[0, 1\] ended .*reset_mask"):
        disabled.step(np.zeros((2, 1)))


@pytest.mark.parametrize("clone", [pickle.loads, copy.deepcopy], ids=["pickle", "deepcopy"])
def test_round_trip_mid_episode_continues_identically(clone):
    env_id, n = "tldr_gym/Acrobot-v0", 3
    envs = make_vec(env_id, n, split="ood", gravity=5.0, max_episode_steps=30)
    envs.reset(seed=5)
    actions = action_batches(env_id, n, 60)
    for a in actions[:20]:
        envs.step(a)
    twin = clone(pickle.dumps(envs)) if clone is pickle.loads else clone(envs)
    for a in actions[20:]:  # through an autoreset
        assert_same(envs.step(a), twin.step(a))
    assert_same(envs.reset(seed=9), twin.reset(seed=9))


def test_results_do_not_depend_on_the_batch_threads():
    env_id, n = "tldr_gym/TwoLinkArm-v0", 6
    one, two = make_vec(env_id, n, n_threads=1), make_vec(env_id, n, n_threads=2)
    assert_same(one.reset(seed=8), two.reset(seed=8))
    for a in action_batches(env_id, n, 100):
        assert_same(one.step(a), two.step(a))


def test_observations_and_info_arrays_share_no_memory():
    envs = make_vec("tldr_gym/TwoLinkArm-v0", 2)
    o1, info1 = envs.reset(seed=0)
    o2, _, _, _, info2 = envs.step(np.zeros((2, 2)))
    o3, *_ = envs.step(np.zeros((2, 2)))
    arrays = [o1, o2, o3] + [v for info in (info1, info2) for v in info.values()]
    for i, a in enumerate(arrays):
        for b in arrays[i + 1 :]:  # only read-only arrays (the every-row masks) may be shared
            assert not np.shares_memory(a, b) or not (a.flags.writeable or b.flags.writeable)
    with pytest.raises(ValueError, match="read-only"):
        info2["_qacc"][0] = False
    o2[:] = np.nan  # a caller's write changes nothing inside
    assert np.isfinite(envs.step(np.zeros((2, 2)))[0]).all()


def test_references_beyond_the_first_table_block_equal_the_single_env():
    """Without a time limit an episode outlives a tabulated block of the reference."""
    env_id, n = "tldr_gym/Pendulum-v0", 2
    envs = TrackingVectorEnv(n, env_spec(env_id).env_cls)
    singles = [env_spec(env_id).env_cls() for _ in range(n)]
    envs.reset(seed=2)
    for i, env in enumerate(singles):
        env.reset(seed=2 + i)
    for t in range(REFERENCE_BLOCK + 10):
        a = np.full((n, 1), 0.1 * math.sin(0.01 * t))
        obs, *_, info = envs.step(a)
        for i, env in enumerate(singles):
            obs_i, *_, info_i = env.step(a[i])
            assert_same(obs[i], obs_i, f"step {t + 1}")
            assert_same(info["reference"][i], info_i["reference"])


def test_get_attr_call_and_render_reach_the_synced_sub_envs():
    env_id, n = "tldr_gym/TwoLinkArm-v0", 2
    ours = make_vec(env_id, n, render_mode="rgb_array", width=64, height=48)
    theirs = make_sync(env_id, n, render_mode="rgb_array", width=64, height=48)
    ours.reset(seed=3), theirs.reset(seed=3)
    for a in action_batches(env_id, n, 15):
        ours.step(a), theirs.step(a)
    for name in ("params", "state", "split", "true_weights"):
        assert_same(ours.get_attr(name), theirs.get_attr(name), name)
    assert [g.bit_generator.state for g in ours.np_random] == [g.bit_generator.state for g in theirs.np_random]
    assert ours.call("true_features", np.zeros(8), indices=[1])[0].shape == (2, 7)
    frames, expected = ours.render(), theirs.render()
    assert len(frames) == n and frames[0].shape == (48, 64, 3)
    for frame, frame_sync in zip(frames, expected):
        np.testing.assert_array_equal(frame, frame_sync)
    plain = make_vec(env_id, 2)
    plain.reset(seed=0)
    assert plain.render() == (None, None)


def test_a_spec_without_a_vector_entry_point_gets_the_generic_vector_env():
    spec = ENVS["tldr_gym/Acrobot-v0"]
    generic = TrackingEnvSpec("tldr_gym/Unregistered-v0", spec.env_cls, spec.system_name).vector_creator
    envs = generic(num_envs=2, max_episode_steps=5)
    assert type(envs) is TrackingVectorEnv and all(type(env) is spec.env_cls for env in envs.envs)
    ours = make_vec("tldr_gym/Acrobot-v0", 2, max_episode_steps=5)
    assert_same(envs.reset(seed=1), ours.reset(seed=1))
    for a in action_batches("tldr_gym/Acrobot-v0", 2, 12):
        assert_same(envs.step(a), ours.step(a))


# accepted parameters on which MuJoCo warns of an unstable step (tests/test_env_hardening.py)
EXTREME = [
    ("tldr_gym/Pendulum-v0", {"damping": 1e12}),
    ("tldr_gym/Pendulum-v0", {"mass": 1e-12, "inertia": 1e-12}),
    ("tldr_gym/Acrobot-v0", {"damping2": 1e12}),
    ("tldr_gym/TwoLinkArm-v0", {"length1": 1e12}),
    ("tldr_gym/TwoLinkArm-v0", {"mass1": 1e-12, "inertia1": 1e-12, "mass2": 1e-12, "inertia2": 1e-12}),
]


@pytest.fixture
def quiet_mujoco():
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda message: None)
    yield
    mujoco.set_mju_user_warning(previous)


@pytest.mark.parametrize("env_id, params", EXTREME, ids=[f"{e.split('/')[1]}-{sorted(p)[0]}" for e, p in EXTREME])
def test_mujocos_instability_warnings_end_the_sub_env_alone_as_in_sync_vector_env(env_id, params, quiet_mujoco):
    """No velocity bound to speak of: only MuJoCo's warning counters can tell these steps diverged."""
    n, diverged = 3, []

    def extreme(ours, theirs):
        ours.set_params(params, indices=[1])
        theirs.envs[1].unwrapped.set_params(params)

    actions = action_batches(env_id, n, 40, scale=0.3)
    run_both(env_id, n, 0, actions, AutoresetMode.NEXT_STEP, events={5: extreme}, max_velocity=1e300)
    envs = make_vec(env_id, n, max_velocity=1e300)
    envs.reset(seed=0)
    for t, a in enumerate(actions):
        if t == 5:
            envs.set_params(params, indices=[1])
        obs, _, _, truncated, info = envs.step(a)
        assert np.isfinite(obs).all()
        if info["diverged"].any():
            assert truncated.tolist() == info["diverged"].tolist() == [False, True, False]
            diverged.append(t)
    assert diverged and diverged[0] >= 5


def test_bad_reset_options_raise_and_leave_the_batch_usable():
    env_id, n = "tldr_gym/Pendulum-v0", 2
    ours = make_vec(env_id, n)
    with pytest.raises(ValueError, match="unknown reset option"):
        ours.reset(seed=0, options={"parms": {}})
    with pytest.raises(ValueError, match="volume"):
        ours.reset(seed=0, options={"params": {"volume": 1.0}})
    theirs = make_sync(env_id, n)  # (Gymnasium's env checker wrapper breaks after a refused reset)
    assert_same(ours.reset(seed=[3, np.int64(4)]), theirs.reset(seed=[3, 4]))
    for a in action_batches(env_id, n, 10):
        assert_same(ours.step(a), theirs.step(a))


SCENARIOS = {
    "realistic": dict(sensing="realistic"),
    "realistic_delay_friction_disturbance": dict(
        sensing="realistic", actuation_delay=1, friction=(0.1, 0.5), disturbance=0.05
    ),
    "friction": dict(friction=0.5),
    "disturbance": dict(disturbance=0.1),
}


@pytest.mark.parametrize("scenario", list(SCENARIOS))
@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_each_sub_env_is_the_single_env_bit_for_bit_in_every_scenario(env_id, scenario):
    """Sensing noise, friction and disturbance: every sub-env equals its single env through the time
    limit and past a noise block (REFERENCE_BLOCK steps), the scenario's info entries included."""
    n, seed, kwargs = 3, 8, SCENARIOS[scenario]
    envs = make_vec(env_id, n, max_episode_steps=REFERENCE_BLOCK + 50, **kwargs)
    singles = [gym.make(env_id, max_episode_steps=REFERENCE_BLOCK + 50, **kwargs) for _ in range(n)]
    obs, info = envs.reset(seed=seed)
    for i, env in enumerate(singles):
        obs_i, info_i = env.reset(seed=seed + i)
        assert_same(obs[i], obs_i, f"reset obs {i}")
        assert {key for key in info if not key.startswith("_")} == set(info_i)
        for key in info_i:
            assert_same(row(info, key, i), info_i[key], f"reset info {i} {key}")
    for t, actions in enumerate(action_batches(env_id, n, REFERENCE_BLOCK + 50, seed=1, scale=0.6)):
        obs, rewards, terminated, truncated, info = envs.step(actions)
        for i, env in enumerate(singles):
            obs_i, reward_i, terminated_i, truncated_i, info_i = env.step(actions[i])
            where = f"step {t + 1}, sub-env {i}"
            assert_same(obs[i], obs_i, f"{where} obs")
            assert (rewards[i], terminated[i], truncated[i]) == (reward_i, terminated_i, truncated_i), where
            assert {key for key in info if not key.startswith("_")} == set(info_i), where
            for key in info_i:
                assert_same(row(info, key, i), info_i[key], f"{where} {key}")
    assert truncated.all()


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_autoreset_equals_sync_vector_env_with_every_scenario_on(env_id, mode):
    n = 3
    kwargs = SCENARIOS["realistic_delay_friction_disturbance"]
    ended = run_both(env_id, n, 5, action_batches(env_id, n, 300, seed=2), mode, max_velocity=6.0, **kwargs)
    assert ended.sum() >= n
