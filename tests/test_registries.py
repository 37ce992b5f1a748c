"""Adding a learner or a method is its own code plus one registration: a toy learner and a toy
method defined in this file alone appear in the CLI, in argument validation and in an evaluation."""

from dataclasses import dataclass

import numpy as np
import pytest
import torch

from tldr_gym.cli import main
from tldr_gym.evaluation import EvaluateConfig, evaluate
from tldr_gym.meta.base import MetaLearner, Predictor
from tldr_gym.meta.registry import LearnerSpec, register_learner, unregister_learner
from tldr_gym.policies.methods import BasePolicy, MethodSpec, check_methods, register_method, unregister_method

ENV = "tldr_gym/Pendulum-v0"


@dataclass
class MeanConfig:
    """A learner with nothing to tune."""

    seed: int = 0
    """unused: every learner's config has a seed"""


class Constant(Predictor):
    def __init__(self, y: np.ndarray):
        self.y = np.asarray(y, dtype=np.float64)

    def predict(self, x: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self.y, (np.atleast_2d(x).shape[0], self.y.shape[0])).copy()


class MeanTorque(MetaLearner):
    """Predicts the mean training torque; adapts to the mean torque of the support set."""

    name = "toy-mean"

    def __init__(self, input_dim, n_outputs, config=None):
        super().__init__(input_dim, n_outputs, config or MeanConfig())
        self.mean = np.zeros(n_outputs)

    def _meta_train(self, tasks, X, Y, M, progress):
        self.mean = np.concatenate([t.y for t in tasks]).mean(axis=0)

    def _adapt(self, x, y):
        return Constant(y.mean(axis=0))

    def prior(self):
        return Constant(self.mean)

    def _checkpoint_tensors(self):
        return {"mean": torch.from_numpy(self.mean)}

    def _restore(self, header, tensors, where):
        self.mean = tensors["mean"].numpy().copy()


class ZeroTorque(BasePolicy):
    def __init__(self, n_actions):
        self.n_actions = n_actions

    def act(self, obs):
        return np.zeros(self.n_actions)


@pytest.fixture
def toys():
    register_learner(
        LearnerSpec(
            "toy-mean",
            MeanConfig,
            MeanTorque,
            presets={ENV: {"rank": None, "config": {}}},
            description="the mean training torque",
        )
    )
    register_method(
        MethodSpec("toy-zero", lambda ctx: ZeroTorque(len(ctx.spec.torque_limits)), description="zero torque")
    )
    yield
    unregister_learner("toy-mean")
    unregister_method("toy-zero")


def test_toys_are_in_the_cli_help_and_the_checks(toys, capsys):
    with pytest.raises(SystemExit):
        main(["evaluate", "--help"])
    help_text = capsys.readouterr().out
    assert "toy-mean" in help_text and "toy-zero" in help_text
    assert check_methods(["toy-mean", "toy-zero"]) == ["toy-mean", "toy-zero"]
    with pytest.raises(ValueError, match="toy-mean.*toy-zero"):
        check_methods(["toy-mea"])
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    assert "toy-mean" in capsys.readouterr().out


def test_toys_train_and_evaluate_like_the_built_in_methods(toys, tmp_path, capsys):
    ck = tmp_path / "ck"
    assert main(["train", "--env", ENV, "--method", "toy-mean", "--out", str(ck / "toy-mean"), "--no-progress"]) == 0
    doc = evaluate(
        EvaluateConfig(
            ENV,
            ["oracle", "toy-mean", "toy-zero"],
            str(tmp_path / "ev"),
            episodes=1,
            checkpoints=str(ck),
            n_jobs=1,
            progress=False,
        )
    )
    rows = {r["method"]: r for r in doc["results"]}
    assert set(rows) == {"oracle", "toy-mean", "toy-zero"}
    assert rows["toy-mean"]["adapted"] and rows["toy-zero"]["effort"] == 0.0
    assert rows["oracle"]["rmse"] < rows["toy-mean"]["rmse"]
    # worker processes know the toys too (they travel with the jobs)
    again = evaluate(
        EvaluateConfig(
            ENV,
            ["toy-mean", "toy-zero"],
            str(tmp_path / "ev2"),
            episodes=2,
            checkpoints=str(ck),
            n_jobs=2,
            progress=False,
        )
    )
    assert {r["method"] for r in again["results"]} == {"toy-mean", "toy-zero"}


def test_unregistered_toys_are_gone(capsys):
    with pytest.raises(ValueError, match="unknown method"):
        check_methods(["toy-mean"])
