"""Realistic sensing: measured angles and velocities, actuator gain error, noise and delay; the truth in info.

Determinism, clones, copies, clipping and a product of two floats (one correctly rounded IEEE operation) are
compared bitwise: same inputs, same results on any CPU. The noise statistics are compared to a statistical
tolerance over seeded draws; computations against the closed form or another library to a stated round-off.
"""

import pickle

import gymnasium as gym
import numpy as np
import pytest
from conftest import ALL_ENV_IDS
from gymnasium.utils.env_checker import check_env

from tldr_gym.envs import SensorModel, measured_info
from tldr_gym.envs.sensing import GROUND_TRUTH_KEYS, MEASURED_KEYS
from tldr_gym.envs.tracking_env import wrap_angle

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")

ARM = "tldr_gym/TwoLinkArm-v0"
DEFAULTS = SensorModel()


def random_actions(env, n_steps, seed=0, scale=0.4):
    limits = np.asarray(env.unwrapped.torque_limits)
    return np.random.default_rng(seed).uniform(-scale * limits, scale * limits, (n_steps, len(limits)))


def run(env, n_steps, seed=0):
    """Reset with ``seed`` and step random torques; (true states before each step, infos, obs)."""
    obs, info = env.reset(seed=seed)
    states, infos, observations = [env.unwrapped.state], [info], [obs]
    for a in random_actions(env, n_steps, seed):
        obs, _, _, truncated, info = env.step(a)
        states.append(env.unwrapped.state)
        infos.append(info)
        observations.append(obs)
        assert not truncated
    return states, infos, observations


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_same_seed_same_params_reference_and_start_in_every_mode(env_id):
    kinds = [
        {},
        {"sensing": "realistic"},
        {"sensing": "realistic", "actuation_delay": 1, "friction": 0.5, "disturbance": 0.05},
    ]
    episodes = []
    for kwargs in kinds:
        env = gym.make(env_id, **kwargs)
        draws = []
        for seed in (3, None, None):  # the episodes after the first draw from the same generator too
            _, info = env.reset(seed=seed)
            draws.append((info["params"], env.unwrapped.state, env.unwrapped.reference_table(0)))
        episodes.append(draws)
    for other in episodes[1:]:
        for (params, state, ref), (params_o, state_o, ref_o) in zip(episodes[0], other):
            assert params == params_o
            np.testing.assert_array_equal(state[0], state_o[0])
            np.testing.assert_array_equal(state[1], state_o[1])
            np.testing.assert_array_equal(ref, ref_o)


def test_ideal_observation_is_the_exact_state_and_info_has_no_measurements():
    env = gym.make(ARM)
    states, infos, observations = run(env, 50)
    for (q, qd), obs, info in zip(states, observations, infos):
        # the env's math.cos/sin (libm) vs NumPy's (its own SIMD loops on some CPUs): 1 ulp apart at most
        np.testing.assert_allclose(obs[:6], np.concatenate([np.cos(q), np.sin(q), qd]), rtol=0, atol=1e-15)
        assert not {"measured_q", "measured_qd", "commanded_torque", "actuator_gain"} & set(info)


def test_realistic_measurements_differ_from_the_truth_by_the_documented_levels():
    env = gym.make(ARM, sensing="realistic", max_episode_steps=5000)
    states, infos, observations = run(env, 3000, seed=1)
    q = np.array([s[0] for s in states])
    qd = np.array([s[1] for s in states])
    measured_q = np.array([i["measured_q"] for i in infos])
    measured_qd = np.array([i["measured_qd"] for i in infos])
    counts = measured_q / DEFAULTS.angle_resolution
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)  # on the encoder's grid, to ~eps * counts
    assert DEFAULTS.angle_resolution == 2 * np.pi / 2**16
    angle_error = (measured_q - q).ravel()
    expected = np.sqrt(DEFAULTS.angle_noise**2 + DEFAULTS.angle_resolution**2 / 12)
    assert abs(angle_error.mean()) < 0.1 * expected
    assert angle_error.std() == pytest.approx(expected, rel=0.05)
    velocity_error = (measured_qd - qd).ravel()
    assert abs(velocity_error.mean()) < 0.1 * DEFAULTS.velocity_noise
    assert velocity_error.std() == pytest.approx(DEFAULTS.velocity_noise, rel=0.05)
    for obs, mq, mqd in zip(observations, measured_q, measured_qd):  # the observation holds the measurements
        np.testing.assert_array_equal(obs[:6], np.concatenate([np.cos(mq), np.sin(mq), mqd]))
    # the noise is white: successive errors uncorrelated
    e = measured_qd[:, 0] - qd[:, 0]
    assert abs(np.corrcoef(e[1:], e[:-1])[0, 1]) < 0.1


def test_quantisation_alone_rounds_to_the_nearest_count():
    bits = 10
    env = gym.make(ARM, sensing="realistic", encoder_bits=bits, angle_noise=0.0, velocity_noise=0.0)
    states, infos, observations = run(env, 400)
    step = 2 * np.pi / 2**bits
    for (q, qd), info in zip(states, infos):
        assert np.all(np.abs(info["measured_q"] - q) <= step / 2 + 1e-12)
        np.testing.assert_array_equal(info["measured_qd"], qd)
    errors = np.concatenate([info["measured_q"] - q for (q, _), info in zip(states, infos)])
    assert errors.std() == pytest.approx(step / np.sqrt(12), rel=0.15)


def test_the_actuator_gain_error_and_torque_noise_are_the_documented_levels():
    limits = np.array([60.0, 30.0])
    gains = []
    residuals = []
    for seed in range(40):
        env = gym.make(ARM, sensing="realistic")
        _, infos, _ = run(env, 25, seed=seed)
        gain = infos[0]["actuator_gain"]
        gains.append(gain)
        for info in infos[1:]:
            np.testing.assert_array_equal(info["actuator_gain"], gain)  # per episode
            residuals.append((info["applied_torque"] - info["commanded_torque"] * gain) / limits)
            np.testing.assert_array_equal(info["joint_torque"], info["applied_torque"])
    gains = np.array(gains)
    assert np.all(np.abs(gains - 1) <= DEFAULTS.torque_gain_error)
    assert (gains - 1).std() == pytest.approx(DEFAULTS.torque_gain_error / np.sqrt(3), rel=0.2)  # uniform
    assert np.std(residuals) == pytest.approx(DEFAULTS.torque_noise, rel=0.1)


def test_without_noise_the_applied_torque_is_the_command_times_the_gain_clipped():
    env = gym.make(ARM, sensing="realistic", torque_noise=0.0, torque_gain_error=0.2)
    env.reset(seed=0)
    gain = env.unwrapped.actuator_gain
    for command in ([10.0, -5.0], [59.0, 29.9], [-100.0, 0.0]):
        info = env.step(np.array(command))[4]
        clipped = np.clip(command, [-60, -30], [60, 30])
        np.testing.assert_array_equal(info["commanded_torque"], clipped)
        np.testing.assert_array_equal(info["applied_torque"], np.clip(clipped * gain, [-60, -30], [60, 30]))


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_the_delay_shifts_the_applied_torque_by_one_step(env_id):
    kwargs = dict(sensing="realistic", torque_noise=0.0, torque_gain_error=0.0)
    delayed = gym.make(env_id, actuation_delay=1, **kwargs)
    _, infos, _ = run(delayed, 30)
    commanded = np.array([i["commanded_torque"] for i in infos[1:]])
    applied = np.array([i["applied_torque"] for i in infos[1:]])
    np.testing.assert_array_equal(applied[0], 0.0)  # nothing was commanded before the first step
    np.testing.assert_array_equal(applied[1:], commanded[:-1])
    prompt = gym.make(env_id, **kwargs)
    _, infos, _ = run(prompt, 30)
    np.testing.assert_array_equal([i["applied_torque"] for i in infos[1:]], [i["commanded_torque"] for i in infos[1:]])


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_scoring_entries_stay_the_truth(env_id):
    """qacc, model_input and joint_torque describe the true transition (V* w* = joint torque);
    tracking_error and the reward come from the true state."""
    env = gym.make(env_id, sensing="realistic", actuation_delay=1)
    base = env.unwrapped
    obs, info = env.reset(seed=2)
    for a in random_actions(env, 40, seed=2):
        q0, qd0 = base.state
        obs, reward, _, _, info = env.step(a)
        q1, qd1 = base.state
        # semi-implicit Euler's qd1 = qd0 + dt qacc, recovered up to cancellation ~eps |qd| / dt ~1e-13
        np.testing.assert_allclose(info["qacc"], (qd1 - qd0) / base.dt, rtol=0, atol=1e-9)
        np.testing.assert_allclose(  # math.sin/cos vs NumPy's: 1 ulp apart at most
            info["model_input"][: 2 * base.n_dof], np.concatenate([np.sin(q0), np.cos(q0)]), rtol=0, atol=1e-15
        )
        predicted = base.true_features(info["model_input"]) @ info["true_weights"]
        np.testing.assert_allclose(predicted, info["joint_torque"], atol=1e-9)  # closed form vs MuJoCo: ~1e-13
        tracked = list(base.tracked_joints)
        # the same difference and wrap, maybe in another order: a few ulps of pi
        np.testing.assert_allclose(info["tracking_error"], wrap_angle(q1[tracked] - info["reference"][0]), atol=1e-12)
        k = len(tracked)
        ref_qd = info["reference"][1]
        effort = np.sum((info["commanded_torque"] / np.asarray(base.torque_limits)) ** 2)
        expected = -(np.sum(info["tracking_error"] ** 2) + 0.1 * np.sum((qd1[tracked] - ref_qd) ** 2) + 1e-3 * effort)
        assert reward == pytest.approx(expected, rel=1e-12, abs=1e-15)  # the same sum, maybe reordered: ulps
        assert k == len(ref_qd)


def test_measured_info_keeps_only_what_a_robot_measures():
    env = gym.make(ARM, sensing="realistic", friction=0.5, disturbance=0.05)
    _, info = env.reset(seed=0)
    step_info = env.step(np.array([1.0, 1.0]))[4]
    for full in (info, step_info):
        seen = measured_info(full)
        assert set(seen) <= set(MEASURED_KEYS)
        assert not set(seen) & set(GROUND_TRUTH_KEYS)
        for key in seen:
            np.testing.assert_array_equal(seen[key], full[key])
    assert set(measured_info(step_info)) == set(MEASURED_KEYS)
    assert set(measured_info(info)) == set(MEASURED_KEYS) - {"commanded_torque"}
    assert set(GROUND_TRUTH_KEYS) <= set(step_info) | {"actuator_gain"}
    seen = measured_info(step_info)
    seen["measured_q"][0] = 99.0
    assert step_info["measured_q"][0] != 99.0  # a copy
    ideal_info = gym.make(ARM).reset(seed=0)[1]
    assert set(measured_info(ideal_info)) == {"time", "reference", "diverged"}
    with pytest.raises(ValueError, match="info = 3 is invalid"):
        measured_info(3)


@pytest.mark.parametrize("autoreset", ["NextStep", "SameStep"])
def test_measured_info_of_the_vector_envs_batched_info(autoreset):
    envs = gym.make_vec(
        ARM,
        3,
        vectorization_mode="vector_entry_point",
        sensing="realistic",
        friction=0.3,
        max_episode_steps=3,
        autoreset_mode=autoreset,
    )
    _, info = envs.reset(seed=0)
    saw_final = False
    for _ in range(4):
        _, _, _, truncated, info = envs.step(np.zeros((3, 2)))
        seen = measured_info(info)
        assert not set(seen) & set(GROUND_TRUTH_KEYS)
        for key in set(MEASURED_KEYS) & set(info):
            assert f"_{key}" in seen and seen[key].shape[0] == 3
        if "final_info" in info:
            assert not set(seen["final_info"]) & set(GROUND_TRUTH_KEYS)
            assert "measured_q" in seen["final_info"] and "final_obs" in seen
            saw_final = True
    assert saw_final == (autoreset == "SameStep")


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_check_env_passes_with_every_scenario(env_id):
    env = gym.make(env_id, sensing="realistic", actuation_delay=1, friction=(0.1, 0.5), disturbance=0.05)
    check_env(env.unwrapped, skip_render_check=True)
    env = gym.make(env_id, sensing="realistic")
    check_env(env.unwrapped, skip_render_check=True)


def test_same_seed_repeats_the_noise_and_a_pickled_env_continues_identically():
    kwargs = dict(sensing="realistic", actuation_delay=1, friction=0.5, disturbance=0.05)
    env_a, env_b = gym.make(ARM, **kwargs).unwrapped, gym.make(ARM, **kwargs).unwrapped
    obs_a, _ = env_a.reset(seed=9)
    obs_b, _ = env_b.reset(seed=9)
    np.testing.assert_array_equal(obs_a, obs_b)
    actions = random_actions(env_a, 20)
    for a in actions[:10]:
        env_a.step(a)
    clone = pickle.loads(pickle.dumps(env_a))
    for a in actions[10:]:
        obs, reward, *_, info = env_a.step(a)
        obs_c, reward_c, *_, info_c = clone.step(a)
        np.testing.assert_array_equal(obs, obs_c)
        assert reward == reward_c
    # a new episode draws new noise and gains
    _, first = env_b.reset(seed=1)
    _, second = env_b.reset()
    assert not np.array_equal(first["actuator_gain"], second["actuator_gain"])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"sensing": "noisy"}, r"sensing = 'noisy' is invalid; valid modes are 'ideal', 'realistic'"),
        ({"sensing": None}, r"sensing = None is invalid"),
        ({"encoder_bits": 12}, r"encoder_bits = 12 is invalid with sensing='ideal'"),
        ({"sensing": "realistic", "encoder_bits": 3}, r"encoder_bits = 3 is invalid.*\[4, 32\]"),
        ({"sensing": "realistic", "encoder_bits": 12.0}, r"encoder_bits = 12.0 is invalid"),
        ({"sensing": "realistic", "angle_noise": -1e-5}, r"angle_noise = -1e-05 is invalid.*\[0, pi"),
        ({"sensing": "realistic", "velocity_noise": float("nan")}, r"velocity_noise = nan is invalid"),
        ({"sensing": "realistic", "torque_gain_error": 1.0}, r"torque_gain_error = 1.0 is invalid.*\[0, 1\)"),
        ({"sensing": "realistic", "torque_noise": "0.1"}, r"torque_noise = '0.1' is invalid"),
        ({"sensing": "realistic", "actuation_delay": 2}, r"actuation_delay = 2 is invalid; valid choices are 0, 1"),
        ({"sensing": "realistic", "actuation_delay": True}, r"actuation_delay = True is invalid"),
    ],
)
def test_bad_sensing_arguments_raise_naming_them(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make(ARM, **kwargs)
    with pytest.raises(ValueError, match=message):
        gym.make_vec(ARM, 2, vectorization_mode="vector_entry_point", **kwargs)
