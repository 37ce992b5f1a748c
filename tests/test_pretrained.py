"""The pretrained checkpoints shipped in the package: what the current code trains, and as good
as documented."""

import json

import gymnasium as gym
import pytest

from tldr_gym import pretrained
from tldr_gym.evaluation import EvaluateConfig, evaluate
from tldr_gym.meta import checkpoint_info, load
from tldr_gym.policies.methods import make_policy
from tldr_gym.training.learners import trained_spec, training_spec

ENVS = ("tldr_gym/Pendulum-v0", "tldr_gym/TwoLinkArm-v0", "tldr_gym/Acrobot-v0")
METHODS = ("tldr", "tldr-rb", "maml", "anil", "coda")
SHIPPED = [(e, m) for e in ENVS for m in METHODS]

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning", "ignore::RuntimeWarning")


def test_every_env_and_learned_method_is_shipped():
    from tldr_gym.policies.rl_checkpoints import RL_METHODS

    assert sorted((e, m) for e, m in pretrained.available() if m not in RL_METHODS) == sorted(SHIPPED)
    assert {k for k in pretrained.index() if k[1] not in RL_METHODS} == set(SHIPPED)
    assert set(pretrained.index()) == set(pretrained.available())  # the same (env id, method) keys


@pytest.mark.parametrize("env_id, method", SHIPPED)
def test_shipped_checkpoint_is_what_the_current_code_trains(env_id, method):
    path = pretrained.path(env_id, method)
    assert trained_spec(path) == training_spec(env_id, method)
    info = checkpoint_info(path)
    assert info["method"] == method and info["metadata"]["env_id"] == env_id
    learner = pretrained.load(env_id.split("/")[-1], method)
    assert learner.name == method
    assert path.stat().st_size < 2_000_000 and (path / "model.safetensors").stat().st_size < 2_000_000


@pytest.mark.parametrize("env_id, method", SHIPPED)
def test_shipped_config_is_what_the_current_code_writes(env_id, method, tmp_path):
    """Loaded and saved again, a shipped checkpoint gives its own files: the whole config.json (a
    config field the code gained since, at its default, fails here until the configs are rewritten:
    scripts/make_pretrained.py --rewrite-configs) and the tensors byte for byte."""
    path = pretrained.path(env_id, method)
    again = load(path, method=method, env_id=env_id).save(tmp_path / "ck", metadata=checkpoint_info(path)["metadata"])
    assert json.loads((again / "config.json").read_text()) == json.loads((path / "config.json").read_text())
    assert (again / "model.safetensors").read_bytes() == (path / "model.safetensors").read_bytes()


def test_a_checkpoint_for_another_method_or_env_is_refused():
    with pytest.raises(ValueError, match="holds method 'maml', asked for 'tldr'"):
        load(pretrained.path("TwoLinkArm-v0", "maml"), method="tldr")
    acrobot = gym.make("tldr_gym/Acrobot-v0")
    with pytest.raises(ValueError, match="TwoLinkArm-v0.*Acrobot-v0"):
        make_policy("tldr", acrobot, checkpoint=pretrained.path("TwoLinkArm-v0", "tldr"))
    with pytest.raises(ValueError, match="shipped are"):
        pretrained.path("TwoLinkArm-v0", "regressor")


def test_evaluate_takes_the_pretrained_models(tmp_path):
    doc = evaluate(
        EvaluateConfig(
            "tldr_gym/Acrobot-v0",
            ["oracle", "tldr"],
            str(tmp_path / "ev"),
            episodes=1,
            checkpoints="pretrained",
            n_jobs=1,
            progress=False,
        )
    )
    rows = {r["method"]: r for r in doc["results"]}
    assert rows["tldr"]["adapted"] and rows["tldr"]["fallbacks"] == 0
    assert rows["tldr"]["rmse"] < 3 * rows["oracle"]["rmse"]


@pytest.mark.slow
@pytest.mark.parametrize("env_id, method", SHIPPED)
def test_shipped_checkpoint_reaches_its_documented_tracking_error(env_id, method, tmp_path):
    documented = pretrained.index()[(env_id, method)]
    doc = evaluate(
        EvaluateConfig(
            env_id,
            [method],
            str(tmp_path / "ev"),
            episodes=documented["episodes"],
            split=documented["split"],
            shots=documented["shots"],
            checkpoints="pretrained",
            n_jobs=1,
            progress=False,
        )
    )
    # the same seeded episodes: equal on this machine; another CPU's round-off stays far inside 10 %
    assert doc["summary"][0]["median_rmse"] <= 1.1 * documented["median_rmse"]
