"""The RL baselines of issue 11: the history observation, the residual action, safe checkpoints,
the learning curve, the shipped policies and the suite's --retrain-rl."""

import json
import pickle
import shutil
import zipfile

import gymnasium as gym
import numpy as np
import pytest

import tldr_gym  # noqa: F401
from tldr_gym import pretrained
from tldr_gym.cli import main
from tldr_gym.controllers.baselines import classical_controller
from tldr_gym.evaluation.loop import rollout
from tldr_gym.policies.methods import make_policy
from tldr_gym.policies.rl import RESIDUAL_FRACTION, HistoryRLPolicy, RLInterface, RLObservation
from tldr_gym.policies.rl_actor import NumpyActor
from tldr_gym.policies.rl_checkpoints import RL_METHODS, check_rl_checkpoint, load_policy, split_method
from tldr_gym.training.rl import RLConfig, import_sb3_zip, make_env, train_rl

PENDULUM, ARM, ACROBOT = "tldr_gym/Pendulum-v0", "tldr_gym/TwoLinkArm-v0", "tldr_gym/Acrobot-v0"

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning", "ignore::UserWarning")


def _entry(prev_obs, obs, torque, n, limits, dt, acc_scale):
    """One transition of the history, written out from its definition."""
    acc = (obs[2 * n : 3 * n] - prev_obs[2 * n : 3 * n]) / (dt * acc_scale)
    return np.concatenate([prev_obs[: 3 * n], acc, torque / limits, [1.0]])


@pytest.mark.parametrize("env_id", [PENDULUM, ARM, ACROBOT])
def test_history_holds_exactly_the_last_h_transitions(env_id):
    h = 3
    interface = RLInterface(history=h, residual=False, action_fraction=0.5)
    env = RLObservation(gym.make(env_id), interface)
    raw = gym.make(env_id)  # the same episode, stepped by hand with the torques the wrapper sent
    base = raw.unwrapped
    n, limits, dt = base.n_dof, np.asarray(base.torque_limits), base.dt
    entry = interface.entry_dim(n, len(limits))
    obs, _ = env.reset(seed=7)
    o, _ = raw.reset(seed=7)
    raws, torques = [o], []
    rng = np.random.default_rng(0)
    k = len(base.tracked_joints)
    assert env.observation_space.shape == (len(o) + 2 * k + h * entry,) and env.observation_space.contains(obs)

    def errors(o):
        q = np.arctan2(o[n : 2 * n], o[:n])[list(base.tracked_joints)]
        qd = o[2 * n : 3 * n][list(base.tracked_joints)]
        e = (o[3 * n : 3 * n + k] - q + np.pi) % (2 * np.pi) - np.pi
        return [e / interface.error_scale, (o[3 * n + k : 3 * n + 2 * k] - qd) / (10 * interface.error_scale)]

    # bitwise: the interface's float64 operations in the same order (rl_obs.features), then the float32 cast
    np.testing.assert_array_equal(obs, np.concatenate([o, *errors(o), np.zeros(h * entry)]).astype(np.float32))
    for t in range(1, 7):
        obs, _, _, _, info = env.step(rng.uniform(-1.2, 1.2, len(limits)).astype(np.float32))
        torques.append(info["torque"])
        o, *_ = raw.step(info["torque"])
        raws.append(o)
        expected = [o, *errors(o)]
        for j in range(1, h + 1):  # j steps back, newest first; zeros (flag 0) before the episode began
            i = t - j
            expected.append(
                _entry(raws[i], raws[i + 1], torques[i], n, limits, dt, interface.acc_scale)
                if i >= 0
                else np.zeros(entry)
            )
        np.testing.assert_array_equal(obs, np.concatenate(expected).astype(np.float32))  # bitwise, as above
    assert np.all(np.abs(np.array(torques)) <= 0.5 * limits)


@pytest.mark.parametrize("env_id", [PENDULUM, ARM, ACROBOT])
def test_residual_action_is_the_nominal_torque_plus_a_bounded_correction(env_id):
    interface = RLInterface.default(residual=True)
    assert interface.action_fraction == RESIDUAL_FRACTION == 0.05
    env = RLObservation(gym.make(env_id), interface)
    raw = gym.make(env_id)
    nominal = classical_controller("nominal", raw)
    limits = np.asarray(raw.unwrapped.torque_limits)
    env.reset(seed=3)
    o, info = raw.reset(seed=3)
    nominal.reset(info)
    rng = np.random.default_rng(1)
    for _ in range(40):
        a = rng.uniform(-5, 5, len(limits))  # far outside [-1, 1]: clipped there
        _, _, _, _, info = env.step(a.astype(np.float32))
        tau_nominal = nominal.act_observation(o)
        correction = RESIDUAL_FRACTION * limits * np.clip(a.astype(np.float32), -1, 1)
        np.testing.assert_allclose(  # the same sum, maybe another order: ulps of torques <= 60 N m, ~1e-14
            info["torque"], np.clip(tau_nominal + correction, -limits, limits), rtol=0, atol=1e-12
        )
        assert np.all(np.abs(info["torque"] - tau_nominal) <= RESIDUAL_FRACTION * limits + 1e-12)
        o, *_ = raw.step(info["torque"])
    # a zero correction is the nominal method, step for step
    zero = RLObservation(gym.make(env_id), interface)
    zero.reset(seed=3)
    o, info = raw.reset(seed=3)
    for _ in range(40):
        _, _, _, _, info = zero.step(np.zeros(len(limits), np.float32))
        np.testing.assert_allclose(info["torque"], nominal.act_observation(o), rtol=0, atol=1e-12)  # as above
        o, *_ = raw.step(info["torque"])


def test_interface_rejects_bad_settings():
    with pytest.raises(ValueError, match="history = -1 is invalid"):
        RLInterface(history=-1)
    with pytest.raises(ValueError, match=r"action_fraction = 2 is invalid; valid range is \(0, 1\]"):
        RLInterface(action_fraction=2)
    with pytest.raises(ValueError, match="must hold exactly"):
        RLInterface.from_json({"history": 8})
    with pytest.raises(ValueError, match="unknown RL method 'sac-x'"):
        RLConfig(PENDULUM, 10, "x", algo="sac-x").method and split_method("sac-x")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A 200-step residual SAC on the pendulum, scored every 100 steps, and its model."""
    root = tmp_path_factory.mktemp("rl")
    cfg = RLConfig(PENDULUM, 200, str(root / "sac-residual"), residual=True, learning_starts=50, eval_every=100)
    meta = train_rl(cfg, progress=False)
    return root, meta


def test_training_writes_the_learning_curve_and_keeps_its_best_policy(tiny):
    root, meta = tiny
    ck = root / "sac-residual"
    assert [r["steps"] for r in meta["curve"]] == [0, 100, 200]
    lines = (ck / "learning_curve.csv").read_text().splitlines()
    assert lines[0].startswith("steps,wall_time,median_steady_rmse") and len(lines) == 4
    assert (ck / "learning_curve.png").stat().st_size > 0
    best = min(meta["curve"], key=lambda r: r["median_steady_rmse"])
    assert meta["selected_step"] == best["steps"] and meta["stopped"] == "budget"
    header = json.loads((ck / "config.json").read_text())
    assert header["method"] == "sac-residual" and header["interface"]["residual"] is True
    assert header["training"]["selected_median_steady_rmse"] == best["median_steady_rmse"]
    # the saved policy scores what the curve says on the same validation episodes
    env = gym.make(PENDULUM, split="train")
    policy = make_policy("sac-residual", env, checkpoint=ck)
    from tldr_gym.evaluation.metrics import episode_metrics

    scores = []
    for s in header["training"]["validation_seeds"]:
        ep = rollout(env, policy, seed=s)
        scores.append(episode_metrics(ep["tracking_error"], ep["applied_torque"], 0, 1000)["steady_rmse"])
    # the training's scoring and this rollout: the same float32 network on float64 inputs equal up to ulps
    # (same machine, same process), in a contracting tracking loop that does not grow them; rtol 1e-6 has margin
    np.testing.assert_allclose(np.median(scores), best["median_steady_rmse"], rtol=1e-6)


def test_training_stops_when_the_curve_flattens(tmp_path):
    cfg = RLConfig(
        PENDULUM, 10_000, str(tmp_path / "sac"), learning_starts=50, eval_every=50, patience=1, plateau_tol=0.99
    )
    meta = train_rl(cfg, progress=False)
    assert meta["stopped"] == "plateau" and meta["steps_trained"] < 10_000
    assert len(meta["curve"]) == 2  # the first evaluation after step 0 cannot improve it 100-fold


def test_save_load_reproduces_the_actions_bit_for_bit(tiny):
    """The policy rebuilt from safetensors + JSON acts as the trained one; the benchmark's
    per-episode policy acts as the training wrapper's loop does."""
    import stable_baselines3 as sb3

    root, _ = tiny
    ck = root / "sac-residual"
    env = gym.make(PENDULUM)
    policy, interface = load_policy(ck, env)
    # the trained model, through stable-baselines3's own pickle-free path: its state dict
    train_env = make_env(PENDULUM, interface)
    model = sb3.SAC("MlpPolicy", train_env, device="cpu", policy_kwargs={"net_arch": [128, 128]})
    from safetensors.torch import load_file

    model.policy.load_state_dict(load_file(str(ck / "policy.safetensors")))
    obs, _ = train_env.reset(seed=11)
    actor = NumpyActor(policy)  # what the benchmark's policies act with: the actor in float64
    torques = []
    for _ in range(60):
        a, _ = model.predict(obs[None], deterministic=True)
        b, _ = policy.predict(obs[None], deterministic=True)
        np.testing.assert_array_equal(a, b)  # bitwise: the same network, weights and torch ops on the same input
        obs, _, _, _, info = train_env.step(actor.predict(obs[None])[0])
        torques.append(info["torque"])
    ep = rollout(env, HistoryRLPolicy(policy, interface, env), seed=11, max_steps=60, record=("applied_torque",))
    # bitwise: the same interface code and the same actor arithmetic on the same inputs
    np.testing.assert_array_equal(ep["applied_torque"], np.array(torques))


def test_the_batch_acts_as_its_episodes_one_at_a_time(tiny):
    from tldr_gym.evaluation.loop import rollout_batch
    from tldr_gym.policies.batched_learned import BatchedHistoryRLPolicy
    from tldr_gym.policies.methods import batched_policy

    root, _ = tiny
    ck = root / "sac-residual"
    from gymnasium.vector import AutoresetMode

    envs = gym.make_vec(PENDULUM, 3, vectorization_mode="vector_entry_point", autoreset_mode=AutoresetMode.DISABLED)
    policy = batched_policy("sac-residual", envs, checkpoint=ck)
    assert isinstance(policy, BatchedHistoryRLPolicy)
    batch = rollout_batch(envs, policy, [5, 6, 7], max_steps=200)
    env = gym.make(PENDULUM)
    for ep, s in zip(batch, [5, 6, 7]):
        alone = rollout(env, make_policy("sac-residual", env, checkpoint=ck), seed=s, max_steps=200)
        # the nominal torque's batched round-off alone (the network sees one row at a time): ~1e-15 on
        # torques ~10 N m, over 200 steps of a contracting loop; 1e-12 leaves margin (not marked numeric:
        # the module's 50 s training fixture would dominate make test-kernels)
        np.testing.assert_allclose(ep["tracking_error"], alone["tracking_error"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(ep["applied_torque"], alone["applied_torque"], rtol=0, atol=1e-12)


class _WritesMarker:
    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_loading_never_unpickles_and_a_zip_needs_the_trust_flag(tiny, tmp_path, monkeypatch, capsys):
    import cloudpickle
    import torch

    root, _ = tiny
    ck = root / "sac-residual"
    env = gym.make(PENDULUM)
    marker = tmp_path / "pwned"
    crafted = tmp_path / "crafted.zip"
    with zipfile.ZipFile(crafted, "w") as z:
        z.writestr("data", pickle.dumps(_WritesMarker(marker)))
    with pytest.raises(ValueError, match="stable-baselines3 .zip.*unpickles"):
        load_policy(crafted, env)
    with pytest.raises(ValueError, match="refused.*trust_pickle=True"):
        import_sb3_zip(crafted, tmp_path / "out", PENDULUM, "sac-residual")
    argv = ["import-rl", str(crafted), "--env", PENDULUM, "--method", "sac-residual", "--out", str(tmp_path / "o")]
    assert main(argv) == 2 and "--trust-pickle" in capsys.readouterr().err
    assert not marker.exists() and not (tmp_path / "o").exists()

    def boom(*args, **kwargs):
        raise AssertionError("unpickled on load")

    with monkeypatch.context() as m:
        for module, name in ((pickle, "loads"), (pickle, "load"), (cloudpickle, "loads"), (torch, "load")):
            m.setattr(module, name, boom)
        policy, interface = load_policy(ck, env)  # safetensors + JSON alone
        make_policy("sac-residual", env, checkpoint=ck)

    # a .zip of one's own, trusted: converted once, then loaded without pickle
    import stable_baselines3 as sb3

    model = sb3.SAC("MlpPolicy", make_env(PENDULUM, interface), device="cpu", policy_kwargs={"net_arch": [32]})
    model.save(tmp_path / "mine.zip")
    out = import_sb3_zip(tmp_path / "mine.zip", tmp_path / "mine", PENDULUM, "sac-residual", trust_pickle=True)
    rebuilt, _ = load_policy(out, env)
    x = make_env(PENDULUM, interface).reset(seed=0)[0][None]
    # bitwise: the same weights (safetensors round-trip) through the same torch code on the same input
    np.testing.assert_array_equal(rebuilt.predict(x, deterministic=True)[0], model.predict(x, deterministic=True)[0])


def _edited(src, dst, change):
    shutil.copytree(src, dst)
    header = json.loads((dst / "config.json").read_text())
    change(header)
    (dst / "config.json").write_text(json.dumps(header))
    return dst


def test_a_checkpoint_that_does_not_match_its_config_is_refused(tiny, tmp_path):
    root, _ = tiny
    ck = root / "sac-residual"
    env = gym.make(PENDULUM)
    with pytest.raises(ValueError, match="holds method 'sac-residual', asked for 'sac'"):
        make_policy("sac", env, checkpoint=ck)
    with pytest.raises(ValueError, match="trained on env 'tldr_gym/Pendulum-v0', asked for 'tldr_gym/Acrobot-v0'"):
        make_policy("sac-residual", gym.make(ACROBOT), checkpoint=ck)

    def history(h):
        h["interface"]["history"] = 4

    with pytest.raises(ValueError, match="observation_space .* is not what tldr_gym/Pendulum-v0 gives"):
        make_policy("sac-residual", env, checkpoint=_edited(ck, tmp_path / "a", history))

    def old(h):
        h["format"] = "tldr-gym-rl/1"

    with pytest.raises(ValueError, match="not a tldr-gym RL checkpoint.*retrain"):
        make_policy("sac-residual", env, checkpoint=_edited(ck, tmp_path / "b", old))

    def arch(h):
        h["policy_kwargs"]["net_arch"] = [64, 64]

    # refused from the weights file's header, before a policy of that size is built
    with pytest.raises(ValueError, match=r"net_arch' = \[64, 64\] is not the weights file's network"):
        make_policy("sac-residual", env, checkpoint=_edited(ck, tmp_path / "c", arch))


SUITE = dict(
    episodes=1,
    quick=True,
    envs=(PENDULUM,),
    methods=("nominal", "sac-residual"),
    splits=("test",),
    references=("sinusoids",),
    sensing=("ideal",),
    scenarios=(),
    sweep=(),
    n_jobs=1,
)


def test_the_suite_trains_the_rl_baselines_with_retrain_rl(tmp_path):
    from tldr_gym.benchmark.suite import SuiteConfig, run_suite

    run_suite(SuiteConfig(out=str(tmp_path), retrain_rl=True, rl_steps=64, **SUITE))
    header = json.loads((tmp_path / "checkpoints" / "Pendulum-v0" / "sac-residual" / "config.json").read_text())
    assert header["method"] == "sac-residual" and header["training"]["steps"] == 64
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert {r["method"] for r in summary["rows"]} == {"nominal", "sac-residual"}
    assert [t["method"] for t in summary["training"]] == ["sac-residual"]
    run_suite(SuiteConfig(out=str(tmp_path), retrain_rl=True, rl_steps=64, **SUITE))  # reused, not retrained
    assert json.loads((tmp_path / "summary.json").read_text())["training"] == []


SHIPPED_RL = [(e, m) for e, m in pretrained.available() if m in RL_METHODS]


def test_the_rl_baselines_are_shipped():
    for env_id in (PENDULUM, ARM):
        assert {(env_id, "ppo"), (env_id, "ppo-residual")} <= set(SHIPPED_RL)


@pytest.mark.parametrize("env_id, method", SHIPPED_RL)
def test_a_shipped_policy_loads_and_matches_its_config(env_id, method):
    path = pretrained.path(env_id, method)
    header = check_rl_checkpoint(path, method, env_id)
    training = header["training"]
    fields = set(RLConfig.__dataclass_fields__)
    cfg = RLConfig(**{k: tuple(v) if k == "net_arch" else v for k, v in training.items() if k in fields})
    assert cfg.method == method and cfg.interface() == RLInterface.from_json(header["interface"])
    assert header["policy_kwargs"]["net_arch"] == list(cfg.net_arch)
    assert training["steps_trained"] <= cfg.steps and training["validation_seeds"]
    assert training["selected_step"] <= training["steps_trained"]
    assert (path / "policy.safetensors").stat().st_size < 2_000_000
    env = gym.make(env_id)
    policy = make_policy(method, env, checkpoints="pretrained")
    assert isinstance(policy, HistoryRLPolicy)
    with pytest.raises(ValueError, match="is an RL policy, not a learner"):
        pretrained.load(env_id, method)
    ep = rollout(env, policy, seed=100_000, max_steps=100)
    assert ep.steps == 100 and not ep.diverged
    assert pretrained.index()[(env_id, method)]["median_steady_rmse"] > 0


def test_the_suite_uses_the_shipped_policies_without_retrain_rl(tmp_path):
    from tldr_gym.benchmark.suite import SuiteConfig, run_suite

    run_suite(SuiteConfig(out=str(tmp_path), **{**SUITE, "methods": ("nominal", "ppo-residual")}))
    copied = tmp_path / "checkpoints" / "Pendulum-v0" / "ppo-residual" / "policy.safetensors"
    assert copied.read_bytes() == (pretrained.path(PENDULUM, "ppo-residual") / "policy.safetensors").read_bytes()
    assert json.loads((tmp_path / "summary.json").read_text())["training"] == []
