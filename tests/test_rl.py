"""SB3 baselines: tiny training runs, domain randomisation, evaluation on the same episodes."""

import json

import pytest

from tldr_gym.cli import main
from tldr_gym.evaluation import EvaluateConfig, evaluate

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning", "ignore::UserWarning")


@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_train_rl_then_evaluate_on_the_controllers_episodes(tmp_path, algo, capsys):
    ck = tmp_path / "ck"
    assert (
        main(["train-rl", "--env", "tldr_gym/Pendulum-v0", "--algo", algo, "--steps", "64", "--out", str(ck / algo)])
        == 0
    )
    assert (ck / algo / "policy.safetensors").exists()
    cfg = json.loads((ck / algo / "config.json").read_text())
    assert cfg["training"]["steps"] == 64 and cfg["method"] == algo and cfg["env_id"] == "tldr_gym/Pendulum-v0"
    doc = evaluate(
        EvaluateConfig(
            "tldr_gym/Pendulum-v0",
            ["oracle", algo],
            str(tmp_path / "ev"),
            episodes=1,
            checkpoints=str(ck),
            n_jobs=1,
            progress=False,
        )
    )
    rows = {r["method"]: r for r in doc["results"]}
    assert rows[algo]["params"] == rows["oracle"]["params"] and rows[algo]["seed"] == rows["oracle"]["seed"]
    assert rows[algo]["steps"] == 1000 or rows[algo]["diverged"]


def test_train_rl_rejects_unknown_algorithm(tmp_path, capsys):
    assert (
        main(
            [
                "train-rl",
                "--env",
                "tldr_gym/Pendulum-v0",
                "--algo",
                "dqn",
                "--steps",
                "10",
                "--out",
                str(tmp_path / "x"),
            ]
        )
        == 2
    )
    assert "valid algorithms are sac, ppo" in capsys.readouterr().err
