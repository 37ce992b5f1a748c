"""Batched MAML, ANIL, CoDA and SB3 policies: each episode of a batch equals the same episode run alone."""

import dataclasses
import warnings
from functools import partial

import gymnasium as gym
import numpy as np
import pytest
import torch
from test_batched_policies import _blow_up_heavy_ones, make_vec, run_singles

from tldr_gym import pretrained
from tldr_gym.controllers.learned import gradient_model
from tldr_gym.evaluation.loop import rollout, rollout_batch
from tldr_gym.meta import checkpoint_info, load
from tldr_gym.policies.batched import BatchedControllerPolicy, PerEpisodePolicies, _row
from tldr_gym.policies.batched_learned import BatchedGradientModel, BatchedHistoryRLPolicy
from tldr_gym.policies.methods import batched_policy, make_policy
from tldr_gym.policies.rl import HistoryRLPolicy
from tldr_gym.policies.rl_actor import NumpyActor
from tldr_gym.policies.rl_checkpoints import load_policy
from tldr_gym.training.rl import RLConfig, train_rl

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning", "ignore::RuntimeWarning")

ARM, ACROBOT, PENDULUM = "tldr_gym/TwoLinkArm-v0", "tldr_gym/Acrobot-v0", "tldr_gym/Pendulum-v0"
LEARNERS = ("maml", "anil", "coda")
SEEDS = (3, 4, 5, 6)
STEPS = 300  # the first adaptation (K = r) and two readaptations (every 100 transitions)
#: (tracking error and applied torque in rad / N m, torque error relative) for the closed-loop
#: runs below (fallbacks and divergence on the arm and the acrobot's MAML). The batched adaptation
#: takes other float32 kernels than the per-episode one (a batched matrix product against one
#: task's, their choice depends on the CPU and the sizes), so the adapted parameters may differ by
#: float32 round-off, and a closed loop grows that: an acrobot's CoDA episodes end 5.9e-8 rad apart
#: after 300 steps. Those runs take a loose 1e-6 rad, 1e-5 N m, 1e-5 relative and leave the
#: equality to :func:`lockstep`.
TOL = {ARM: (1e-6, 1e-5, 1e-5), ACROBOT: (1e-6, 1e-5, 1e-5), PENDULUM: (1e-6, 1e-5, 1e-5)}
#: the torque of one control step given identical inputs, relative to the torque limits: a float32
#: network's outputs to 1e-5 (6e-8 relative round-off per operation; measured 4e-9 to 3.0e-8 of
#: the limits over every learner and env, the worst MAML on the arm); the RL baselines' float64
#: actor gives each row of a batch bit for bit (policies.rl_actor: one fixed order per row), so
#: only the residual's batched float64 nominal torque differs (measured worst 5.9e-17 of the limits)
STEP_TOL = {"gradient": 1e-5, "rl": 1e-12}


def lockstep(env_id, method, ck, seeds=SEEDS, steps=STEPS, rel=STEP_TOL["gradient"]):
    """The batched policy and the per-episode ones given identical inputs at every step: the
    vector env's observations and infos (its rows are a single env's bit for bit), stepped with
    the per-episode torques. Each step's batched torques equal the per-episode ones to ``rel``
    of the torque limits (round-off cannot grow through the plant); at the end the fallbacks,
    adapted flags and closed-loop torque errors agree (the same steps scored, so relative
    ``100 rel``: a squared-error ratio of predictions off by ``rel``)."""
    envs = make_vec(env_id, len(seeds))
    policy = batched_policy(method, envs, checkpoint=ck, score_model=True)
    singles = [make_policy(method, gym.make(env_id), checkpoint=ck, score_model=True) for _ in seeds]
    limits = np.asarray(envs.unwrapped.single_action_space.high)
    obs, info = envs.reset(seed=list(seeds))
    policy.reset(info)
    for i, single in enumerate(singles):
        single.reset(_row(info, i))
    worst = 0.0
    for t in range(steps):
        action = policy.act(obs)
        alone = np.stack([single.act(o) for single, o in zip(singles, obs)])
        worst = max(worst, float(np.max(np.abs(action - alone) / limits)))
        np.testing.assert_allclose(action, alone, rtol=0, atol=rel * limits.max(), err_msg=f"step {t}")
        obs, _, terminated, truncated, info = envs.step(alone)
        assert not (np.any(terminated) or np.any(truncated)), t
        policy.observe(info)
        for i, single in enumerate(singles):
            single.observe(_row(info, i))
    for b, single in zip(policy.diagnostics(), singles):
        diag = single.diagnostics()
        assert (b["fallbacks"], b["adapted"]) == (diag["fallbacks"], diag["adapted"])
        if diag.get("torque_error") is not None:
            assert b["torque_error"] == pytest.approx(diag["torque_error"], rel=100 * rel, abs=1e-12)
        else:
            assert b.get("torque_error") is None
    return policy, worst


def assert_equivalent(batch, singles, tol):
    """Per episode: the same steps, divergence, fallbacks and adapted flags; records and torque errors to ``tol``."""
    angle, torque, relative = tol
    assert len(batch) == len(singles)
    for b, (single, diag) in zip(batch, singles):
        assert (b.seed, b.steps, b.diverged) == (single.seed, single.steps, single.diverged)
        assert b.params == single.params
        assert b.diagnostics["fallbacks"] == diag["fallbacks"]
        assert b.diagnostics["adapted"] == diag["adapted"]
        assert b["tracking_error"].shape == single["tracking_error"].shape
        np.testing.assert_allclose(b["tracking_error"], single["tracking_error"], rtol=0, atol=angle)
        np.testing.assert_allclose(b["applied_torque"], single["applied_torque"], rtol=0, atol=torque)
        if diag.get("torque_error") is not None:
            assert b.diagnostics["torque_error"] == pytest.approx(diag["torque_error"], rel=relative)
        else:
            assert b.diagnostics.get("torque_error") is None


def run_both(env_id, method, ck, seeds=SEEDS, steps=STEPS, events=()):
    envs = make_vec(env_id, len(seeds))
    policy = batched_policy(method, envs, checkpoint=ck, score_model=True)
    batch = rollout_batch(envs, policy, seeds, max_steps=steps, events=events)
    singles = run_singles(
        env_id, lambda env: make_policy(method, env, checkpoint=ck, score_model=True), seeds, steps, events=events
    )
    return policy, batch, singles


@pytest.mark.numeric
@pytest.mark.parametrize("method", LEARNERS)
@pytest.mark.parametrize("env_id", [ARM, ACROBOT, PENDULUM])
def test_gradient_learner_batch_equals_episodes_one_at_a_time(env_id, method):
    policy, worst = lockstep(env_id, method, pretrained.path(env_id, method))
    assert isinstance(policy, BatchedControllerPolicy)  # vectorised, not the per-episode loop
    model = policy.controller.model
    assert isinstance(model, BatchedGradientModel)
    assert all(model.adapted)
    assert (model.n_updates + model.n_rejected == 3).all()  # the first adaptation and two readaptations


def _with_config(tmp_path, env_id, method, **changes):
    """The pretrained checkpoint of ``method`` with its config changed (a step size far too large)."""
    source = pretrained.path(env_id, method)
    learner = load(source, method=method, env_id=env_id)
    learner.config = dataclasses.replace(learner.config, **changes)
    return learner.save(tmp_path / method, metadata=checkpoint_info(source)["metadata"])


def _warnings_of(run):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        out = run()
    return out, sorted(str(w.message) for w in caught if issubclass(w.category, RuntimeWarning))


@pytest.mark.parametrize(("method", "changes"), [("maml", {"inner_lr": 30.0}), ("coda", {"adapt_lr": 50.0})])
def test_fallbacks_per_episode_as_alone(tmp_path, method, changes):
    ck = _with_config(tmp_path, ARM, method, **changes)
    envs = make_vec(ARM, len(SEEDS))
    policy = batched_policy(method, envs, checkpoint=ck, score_model=True)
    batch, batch_warnings = _warnings_of(lambda: rollout_batch(envs, policy, SEEDS, max_steps=STEPS))
    single_warnings = []
    singles = []
    for seed in SEEDS:
        env = gym.make(ARM)
        one = make_policy(method, env, checkpoint=ck, score_model=True)
        ep, messages = _warnings_of(partial(rollout, env, one, seed=seed, max_steps=STEPS))
        singles.append((ep, one.diagnostics()))
        single_warnings.append(messages)
    assert_equivalent(batch, singles, TOL[ARM])
    # the same fallbacks, episode by episode, with the same warnings
    model = policy.controller.model
    assert [sorted(m) for m in model.messages] == single_warnings
    assert batch_warnings == sorted(m for ms in single_warnings for m in ms)
    assert sum(map(len, single_warnings)) > 0


def test_diverging_episode_ends_alone_as_alone():
    seeds = tuple(range(6))
    events = [_blow_up_heavy_ones(150)]  # after the first adaptation, before the readaptation at 107 + 100
    policy, batch, singles = run_both(ACROBOT, "maml", pretrained.path(ACROBOT, "maml"), seeds, events=events)
    assert isinstance(policy.controller.model, BatchedGradientModel)
    assert_equivalent(batch, singles, TOL[ACROBOT])
    ended = [b.diverged for b in batch]
    assert any(ended) and not all(ended), ended
    for b in batch:
        assert b.steps < STEPS if b.diverged else b.steps == STEPS


@pytest.mark.numeric
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("method", LEARNERS)
def test_episodes_out_of_step_adapt_at_their_own_steps(method):
    """Transitions that are not finite are skipped per episode, so the episodes come due at
    different steps; each still adapts as its per-episode model does."""
    learner = pretrained.load(ARM, method)
    n, steps = 4, 230
    rng = np.random.default_rng(0)
    xs = rng.uniform(-1.0, 1.0, (steps, n, 8))
    ys = rng.normal(0.0, 2.0, (steps, n, 2))
    xs[[2, 3, 4], 1] = np.nan  # episode 1 skips three transitions before its first adaptation
    ys[120, 2] = np.inf  # episode 2 skips one between its first adaptation and the next
    late = np.array([True, True, True, False])  # episode 3 sees nothing before t = 100: its first
    # adaptation (7 transitions) comes due with episode 0's second (50): two groups at one step
    batched = BatchedGradientModel(learner, n, shots=7, readapt_every=100, window=50)
    singles = [gradient_model(learner, 7) for _ in range(n)]
    probe = rng.uniform(-1.0, 1.0, (n, 8))
    for t in range(steps):
        m = late if t < 100 else np.ones(n, dtype=bool)
        batched.observe(xs[t], ys[t], m, {})
        for i, model in enumerate(singles):
            if m[i]:
                model.observe(xs[t, i], ys[t, i])
        if t in (6, 9, 106, 109, 206, 207, 229):
            expected = np.stack([model.predictor.predict(probe[i : i + 1])[0] for i, model in enumerate(singles)])
            # the batched float32 networks against the per-episode ones: to 1e-5 of the outputs' scale
            got = batched.predict(probe, np.arange(n))
            np.testing.assert_allclose(got, expected, rtol=0, atol=1e-5 * float(np.abs(expected).max()))
            assert batched.adapted.tolist() == [model.adapted for model in singles]
    assert batched.n_updates.tolist() == [model.n_updates for model in singles]
    assert batched.n_rejected.tolist() == [model.n_rejected for model in singles]
    # due at t = 6, 106, 206 (episode 0); 9, 109, 209 (1); 6, 106, 207 (2); 106, 206 (3)
    assert (batched.n_updates + batched.n_rejected).tolist() == [3, 3, 3, 2]


@pytest.mark.numeric
@pytest.mark.parametrize("steps", [None, 0, 3])
@pytest.mark.parametrize("method", LEARNERS)
def test_adapt_batch_equals_adapt_task_by_task(method, steps):
    learner = pretrained.load(ARM, method)
    options = {} if steps is None else {"steps": steps}
    rng = np.random.default_rng(1)
    xs = rng.uniform(-1.0, 1.0, (5, 12, 8))
    ys = rng.normal(0.0, 3.0, (5, 12, 2))
    ys[3] *= 1e150  # the support loss is finite at the prior and overflows to inf along the steps
    xs[4] *= 1e200  # inputs out of range: the prior's own loss is not finite, the prior comes back
    (result, got) = _warnings_of(partial(learner.adapt_batch, xs, ys, **options))
    alone, expected = [], []
    for i in range(5):
        pred, messages = _warnings_of(partial(learner.adapt, xs[i], ys[i], **options))
        alone.append(pred)
        expected.append(messages)
    assert got == sorted(m for ms in expected for m in ms)
    assert [sorted(m) for m in result.messages] == expected
    assert result.fell_back.tolist() == [p.fell_back for p in alone]
    assert result.fell_back[4]
    if method == "maml" and steps is None:
        assert result.fell_back[3]
    # two computations (a batched matrix product against one task's, kernels the CPU picks): the
    # float32 parameters after the steps to 1e-5 of each layer's scale, the support loss to 1e-5
    net = result.network
    for i, pred in enumerate(alone):
        if np.isfinite(pred.support_loss):
            assert result.support_loss[i] == pytest.approx(pred.support_loss, rel=1e-5)
        for layers, own in ((net.weights, pred.net.weights), (net.biases, pred.net.biases)):
            for batched_layer, layer in zip(layers, own):  # a shared layer (ANIL's body) is 2-D
                mine = batched_layer[i] if batched_layer.ndim == layer.ndim + 1 else batched_layer
                scale = float(np.abs(np.asarray(layer)).max(initial=1.0))
                np.testing.assert_allclose(mine, layer, rtol=0, atol=1e-5 * scale)


def test_adapt_batch_refuses_bad_support_sets():
    learner = pretrained.load(ARM, "maml")
    with pytest.raises(ValueError, match=r"shape \(n >= 1, K >= 1, 8\), got \(4, 8\)"):
        learner.adapt_batch(np.zeros((4, 8)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"targets must have shape \(2, 3, 2\), got \(2, 3, 1\)"):
        learner.adapt_batch(np.zeros((2, 3, 8)), np.zeros((2, 3, 1)))
    bad = np.zeros((2, 3, 8))
    bad[1, 0, 0] = np.nan
    with pytest.raises(ValueError, match="inputs of task 1 contain NaN"):
        learner.adapt_batch(bad, np.zeros((2, 3, 2)))
    with pytest.raises(ValueError, match="steps = -1 is invalid"):
        learner.adapt_batch(np.zeros((2, 3, 8)), np.zeros((2, 3, 2)), steps=-1)
    with pytest.raises(ValueError, match="shots = 0 is invalid"):
        BatchedGradientModel(learner, 3, shots=0)
    with pytest.raises(ValueError, match="has no adapt_batch"):
        BatchedGradientModel(pretrained.load(ARM, "tldr"), 3, shots=7)


# -- stable-baselines3 ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sac_checkpoints(tmp_path_factory):
    """A tiny SAC per env (64 training steps, as tests/test_rl.py trains them)."""
    root = tmp_path_factory.mktemp("sac")
    out = {}
    for env_id in (ARM, ACROBOT):
        out[env_id] = root / env_id.split("/")[-1]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            train_rl(RLConfig(env_id, 64, str(out[env_id])), progress=False)
    return out


@pytest.mark.numeric
@pytest.mark.parametrize("method", ["ppo", "ppo-residual"])
@pytest.mark.parametrize("env_id", [ARM, ACROBOT, PENDULUM])
def test_rl_batch_equals_episodes_one_at_a_time(env_id, method):
    policy, worst = lockstep(env_id, method, pretrained.path(env_id, method), rel=STEP_TOL["rl"])
    assert isinstance(policy, BatchedHistoryRLPolicy)
    if method == "ppo":  # no nominal torque: the actor's rows are bit for bit the episodes' own
        assert worst == 0.0


@pytest.mark.numeric
@pytest.mark.parametrize("method", ["ppo", "ppo-residual", "sac"])
def test_numpy_actor_is_sb3s_deterministic_action_in_float64(method, sac_checkpoints):
    ck = sac_checkpoints[ARM] if method == "sac" else pretrained.path(ARM, method)
    env = gym.make(ARM)
    model, _ = load_policy(ck, env, method)
    actor = NumpyActor(model)
    x = np.random.default_rng(0).normal(size=(23, actor.obs_dim)).astype(np.float32)
    got = actor.predict(x)
    # torch's float32 pass against float64: 6e-8 relative round-off per operation over three
    # layers of at most 128 terms (measured at most 2.4e-7 on actions in [-1, 1])
    expected = np.concatenate([model.predict(x[i : i + 1], deterministic=True)[0] for i in range(len(x))])
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-5)
    # one fixed summation order per row: any batch gives every row bit for bit
    assert np.array_equal(got, np.concatenate([actor.predict(x[i : i + 1]) for i in range(len(x))]))
    assert np.array_equal(got[5:12], actor.predict(x[5:12]))
    with pytest.raises(ValueError, match=rf"features must have shape \(n, {actor.obs_dim}\)"):
        actor.predict(x[:, :-1])


def test_sac_non_finite_action_is_zero_torque_for_that_episode_alone(sac_checkpoints):
    env = gym.make(ARM)
    model, interface = load_policy(sac_checkpoints[ARM], env)
    limits = np.asarray(env.unwrapped.torque_limits)
    batched = BatchedHistoryRLPolicy(model, interface, env, 3)
    obs = np.stack([env.reset(seed=s)[0] for s in range(3)])
    obs[1, 0] = np.nan  # SB3 turns it into a NaN action (once torch stops refusing a NaN mean)
    batched.reset({})
    alone = [HistoryRLPolicy(model, interface, env) for _ in range(3)]
    validate = torch.distributions.Distribution._validate_args
    torch.distributions.Distribution.set_default_validate_args(False)
    try:
        actions = batched.act(obs)
        expected = np.stack([p.act(o) for p, o in zip(alone, obs)])
    finally:
        torch.distributions.Distribution.set_default_validate_args(validate)
    np.testing.assert_allclose(actions, expected, rtol=0, atol=STEP_TOL["rl"] * limits.max())
    assert actions[1].tolist() == [0.0, 0.0] and np.all(np.abs(actions) <= limits)
    assert [d["fallbacks"] for d in batched.diagnostics()] == [p.diagnostics()["fallbacks"] for p in alone] == [0, 1, 0]
    with pytest.raises(ValueError, match=r"observations must have shape \(3, 12\)"):
        batched.act(obs[:2])


def test_random_stays_per_episode():
    envs = make_vec(ARM, 2)
    assert isinstance(batched_policy("random", envs, seed=[0, 1]), PerEpisodePolicies)
