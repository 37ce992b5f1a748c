"""Batched policies and rollouts: each episode of a batch equals the same episode run alone (1e-9 rad)."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from tldr_gym import pretrained
from tldr_gym.controllers import FixedModel, TorqueFunction
from tldr_gym.controllers.baselines import make_controller
from tldr_gym.evaluation.episode import payload_event
from tldr_gym.evaluation.loop import Event, rollout, rollout_batch
from tldr_gym.policies.batched import BatchedControllerPolicy, BatchedTrackingController, PerEpisodePolicies
from tldr_gym.policies.methods import batched_policy, make_policy
from tldr_gym.policies.policy import ControllerPolicy

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")

ENVS = ("tldr_gym/Pendulum-v0", "tldr_gym/TwoLinkArm-v0", "tldr_gym/Acrobot-v0")
METHODS = ("oracle", "nominal", "pd", "regressor", "tldr")
SEEDS = (3, 4, 5, 6)
STEPS = 300
#: rad: these controllers and models are float64 NumPy, a batch's row the episode's to a few ulps
#: of a batched product, and 300 steps of tracking keep that below 1e-9 rad (make test-kernels
#: checks it under other kernels; the float32 networks: tests/test_batched_learned.py's lockstep)
TOL = 1e-9


def make_vec(env_id, n, **kwargs):
    return gym.make_vec(
        env_id,
        n,
        vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode.DISABLED,
        max_episode_steps=1000,
        **kwargs,
    )


def checkpoint(method, env_id):
    return pretrained.path(env_id, method) if method in ("tldr", "maml") else None


def assert_equivalent(batch, singles):
    """Per episode: the same steps, divergence, fallbacks and records (to TOL), torque errors to 1e-9."""
    assert len(batch) == len(singles)
    for b, (single, diag) in zip(batch, singles):
        assert (b.seed, b.steps, b.diverged) == (single.seed, single.steps, single.diverged)
        assert b.params == single.params
        assert b.diagnostics["fallbacks"] == diag["fallbacks"]
        assert b.diagnostics["adapted"] == diag["adapted"]
        for name in single.records:
            assert b[name].shape == single[name].shape, name
            np.testing.assert_allclose(b[name], single[name], rtol=0, atol=TOL, err_msg=name)
        np.testing.assert_allclose(b.rewards, single.rewards, rtol=0, atol=1e-9)
        if diag.get("torque_error") is not None:
            assert b.diagnostics["torque_error"] == pytest.approx(diag["torque_error"], rel=1e-6, abs=1e-9)
        else:
            assert b.diagnostics.get("torque_error") is None


def run_singles(env_id, build, seeds=SEEDS, steps=STEPS, events=(), **env_kwargs):
    env = gym.make(env_id, **env_kwargs)
    out = []
    for seed in seeds:
        policy = build(env)
        ep = rollout(env, policy, seed=seed, max_steps=steps, events=events)
        out.append((ep, policy.diagnostics()))
    return out


@pytest.mark.numeric
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("env_id", ENVS)
def test_batch_equals_episodes_one_at_a_time(env_id, method):
    ck = checkpoint(method, env_id)
    envs = make_vec(env_id, len(SEEDS))
    policy = batched_policy(method, envs, checkpoint=ck, score_model=True)
    assert isinstance(policy, BatchedControllerPolicy)  # vectorised, not the per-episode loop
    batch = rollout_batch(envs, policy, SEEDS, max_steps=STEPS)
    singles = run_singles(env_id, lambda env: make_policy(method, env, checkpoint=ck, score_model=True))
    assert_equivalent(batch, singles)
    assert all(b.steps == STEPS and not b.diverged for b in batch)


def test_a_method_with_no_batched_form_runs_per_episode_and_matches():
    """Random torques (one seeded generator per episode) run as one policy per sub-env; the
    gradient learners and SB3 policies are batched (tests/test_batched_learned.py)."""
    env_id = "tldr_gym/Pendulum-v0"
    envs = make_vec(env_id, 2)
    policy = batched_policy("random", envs, seed=list(SEEDS[:2]))
    assert isinstance(policy, PerEpisodePolicies)
    batch = rollout_batch(envs, policy, SEEDS[:2], max_steps=120)
    seeds = iter(SEEDS[:2])
    singles = run_singles(env_id, lambda env: make_policy("random", env, seed=next(seeds)), SEEDS[:2], 120)
    assert_equivalent(batch, singles)


def _flaky_model(env):
    """The nominal model, but not finite wherever the (first) joint angle's sine exceeds 0.02: PD fallbacks."""
    system = env.unwrapped.system
    nominal = system.weights(system.distribution.mean())
    n = system.n_dof

    def torque(x):
        y = system.features(x) @ nominal
        y[x[:, 0] > 0.02] = np.nan
        return y

    assert n >= 1
    return FixedModel(TorqueFunction(torque))


@pytest.mark.parametrize("env_id", ENVS)
def test_pd_fallbacks_counted_per_episode_as_alone(env_id):
    envs = make_vec(env_id, len(SEEDS))
    single_env = gym.make(env_id)
    ctrl = make_controller(single_env, _flaky_model(single_env))
    policy = BatchedControllerPolicy(BatchedTrackingController.from_controller(ctrl, len(SEEDS)))
    batch = rollout_batch(envs, policy, SEEDS, max_steps=STEPS)
    singles = run_singles(env_id, lambda env: ControllerPolicy(make_controller(env, _flaky_model(env))))
    assert_equivalent(batch, singles)
    counts = [b.diagnostics["fallbacks"] for b in batch]
    assert max(counts) > 0 and len(set(counts)) > 1, counts


def _blow_up_heavy_ones(step):
    """Before ``step``, a huge damping on the episodes whose distal link is heavy: MuJoCo flags the
    next step unstable and the env ends that episode as diverged, the others go on."""

    def apply(env):
        params = env.unwrapped.params
        if params.mass2 > 1.0:
            env.unwrapped.set_params({"damping2": 1e12})

    return Event(step, apply)


@pytest.mark.parametrize("method", ["nominal", "regressor"])
def test_diverging_episode_truncated_alone_as_alone(method):
    env_id = "tldr_gym/Acrobot-v0"
    seeds = tuple(range(8))
    events = [_blow_up_heavy_ones(120)]
    envs = make_vec(env_id, len(seeds))
    batch = rollout_batch(envs, batched_policy(method, envs), seeds, max_steps=STEPS, events=events)
    singles = run_singles(env_id, lambda env: make_policy(method, env), seeds, events=events)
    assert_equivalent(batch, singles)
    ended = [b.diverged for b in batch]
    assert any(ended) and not all(ended), ended
    for b in batch:
        assert b.steps < STEPS if b.diverged else b.steps == STEPS


def test_payload_event_applied_to_every_episode_as_alone():
    env_id = "tldr_gym/TwoLinkArm-v0"
    events = [payload_event(STEPS // 2)]
    envs = make_vec(env_id, len(SEEDS))
    batch = rollout_batch(envs, batched_policy("regressor", envs), SEEDS, max_steps=STEPS, events=events)
    singles = run_singles(env_id, lambda env: make_policy("regressor", env), events=events)
    assert_equivalent(batch, singles)
    before = rollout_batch(envs, batched_policy("regressor", envs), SEEDS, max_steps=STEPS)
    assert not np.allclose(before[0]["tracking_error"], batch[0]["tracking_error"])


def test_bad_batches_raise():
    env_id = "tldr_gym/TwoLinkArm-v0"
    envs = make_vec(env_id, 3)
    policy = batched_policy("oracle", envs)
    obs, info = envs.reset(seed=0)
    policy.reset(info)
    with pytest.raises(ValueError, match=r"shape \(n, obs_dim\) = \(3, 12\), got \(2, 12\)"):
        policy.act(obs[:2])
    bad = obs.copy()
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="sub-env 1 must be finite"):
        policy.act(bad)
    with pytest.raises(ValueError, match="one seed per sub-env"):
        rollout_batch(envs, policy, [0, 1], max_steps=5)
    with pytest.raises(ValueError, match="cannot record"):
        rollout_batch(envs, policy, [0, 1, 2], max_steps=5, record=["nope"])
    nextstep = gym.make_vec(env_id, 3, vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match="DISABLED"):
        rollout_batch(nextstep, batched_policy("oracle", nextstep), [0, 1, 2], max_steps=5)
    with pytest.raises(ValueError, match="policy is for 3 episodes"):
        rollout_batch(make_vec(env_id, 2), policy, [0, 1], max_steps=5)
