"""Learned models in the loop: TLDR's least squares + RLS path, gradient learners, checkpoints."""

import json
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import pytest

from tldr_gym.cli import main
from tldr_gym.controllers import tldr_model
from tldr_gym.controllers.baselines import make_controller
from tldr_gym.evaluation import EvaluateConfig, evaluate
from tldr_gym.evaluation.loop import rollout
from tldr_gym.meta import LinearPredictor, TaskLinearLearner
from tldr_gym.policies.policy import ControllerPolicy

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning", "ignore::RuntimeWarning")


@dataclass
class NoConfig:
    seed: int = 0


class TrueFeatureLearner(TaskLinearLearner):
    """A stand-in TLDR whose learned features are the true ones: the wiring must then match the
    true-regressor baseline."""

    name = "true-features"

    def __init__(self, system):
        super().__init__(system.input_dim, system.n_outputs, NoConfig())
        self.system = system
        rng = np.random.default_rng(0)
        ws = np.stack([system.weights(system.distribution.sample(rng, "train")) for _ in range(200)])
        self._mu, self._cov = ws.mean(0), np.cov(ws, rowvar=False)

    @property
    def rank(self):
        return self.system.rank

    @property
    def noise_var(self):
        return 1e-4

    def features(self, x):
        return self.system.features(x)

    def prior(self):
        return LinearPredictor(self.features, self._mu, covariance=self._cov, noise_var=self.noise_var)

    def _meta_train(self, tasks, X, Y, M, progress):
        raise NotImplementedError

    def _adapt(self, x, y):
        raise NotImplementedError

    def _checkpoint_tensors(self):
        raise NotImplementedError

    def _restore(self, header, tensors, where):
        raise NotImplementedError


def run_episode(env, controller, seed, max_steps=None):
    """One episode through the package's rollout loop: tracking errors, applied torques, diverged."""
    ep = rollout(env, ControllerPolicy(controller), seed=seed, max_steps=max_steps)
    return {"errors": ep["tracking_error"], "torques": ep["applied_torque"], "diverged": ep.diverged}


@pytest.mark.parametrize("env_id", ["tldr_gym/TwoLinkArm-v0", "tldr_gym/Acrobot-v0"])
def test_tldr_path_with_exact_features_tracks_like_the_oracle(env_id):
    env = gym.make(env_id, split="ood")
    learner = TrueFeatureLearner(env.unwrapped.system)
    ctrl = make_controller(env, tldr_model(learner, shots=14, forgetting=0.995))
    out = run_episode(env, ctrl, seed=21, max_steps=400)
    assert ctrl.fallbacks == 0
    assert np.sqrt(np.mean(out["errors"][250:] ** 2)) < 1e-4
    np.testing.assert_allclose(ctrl.model.predictor.weights, env.unwrapped.true_weights, rtol=2e-2, atol=2e-3)


@pytest.fixture(scope="module")
def tiny_checkpoints(tmp_path_factory):
    """Tiny TLDR, MAML and CoDA checkpoints for the pendulum (a few optimiser steps each)."""
    from tldr_gym.meta import make_learner
    from tldr_gym.training.transitions import env_tasks

    root = tmp_path_factory.mktemp("ck")
    tasks = env_tasks("tldr_gym/Pendulum-v0", 4, 60, seed=0, rows="both")
    for method, cfg in (("tldr", {"steps": 40}), ("maml", {"steps": 3}), ("coda", {"steps": 20})):
        learner = make_learner(method, 4, 1, 3, **cfg)
        learner.meta_train(tasks)
        learner.save(root / method, metadata={"env_id": "tldr_gym/Pendulum-v0"})
    return root


@pytest.mark.slow
def test_learned_methods_run_on_the_same_episodes_and_never_send_nan(tiny_checkpoints, tmp_path):
    doc = evaluate(
        EvaluateConfig(
            "tldr_gym/Pendulum-v0",
            ["oracle", "tldr", "maml", "coda"],
            str(tmp_path / "ev"),
            episodes=1,
            checkpoints=str(tiny_checkpoints),
            n_jobs=1,
            progress=False,
        )
    )
    rows = {r["method"]: r for r in doc["results"]}
    assert {r["seed"] for r in rows.values()} == {rows["oracle"]["seed"]}
    for m in ("tldr", "maml", "coda"):
        assert rows[m]["adapted"]
        assert np.isfinite(rows[m]["rmse"]) and rows[m]["effort"] > 0
    data = json.loads((tmp_path / "ev" / "tracking.json").read_text())
    assert [s["method"] for s in data["summary"]] == ["oracle", "tldr", "maml", "coda"]


@pytest.mark.slow
def test_rollout_with_a_learned_method(tiny_checkpoints, tmp_path, capsys):
    plot = tmp_path / "ro.png"
    assert (
        main(
            [
                "rollout",
                "--env",
                "tldr_gym/Pendulum-v0",
                "--method",
                "tldr",
                "--checkpoint",
                str(tiny_checkpoints / "tldr"),
                "--steps",
                "50",
                "--plot",
                str(plot),
            ]
        )
        == 0
    )
    assert plot.stat().st_size > 0
    assert "tldr" in capsys.readouterr().out


def test_adaptive_controller_default_shots_are_the_true_rank():
    """The README's loop: a learner with more features than the true rank still adapts after
    K = r shots, r the env's true rank."""
    from tldr_gym.controllers import adaptive_controller
    from tldr_gym.meta import make_learner
    from tldr_gym.training.transitions import env_tasks

    tasks = env_tasks("tldr_gym/Pendulum-v0", 3, 40, seed=0, rows="both")
    learner = make_learner("tldr", 4, 1, 5, steps=20).meta_train(tasks)
    env = gym.make("tldr_gym/Pendulum-v0", split="test")
    ctrl = adaptive_controller(env, learner)
    assert ctrl.model.shots == env.unwrapped.system.rank == 3
    obs, info = env.reset(seed=0)
    ctrl.reset()
    for _ in range(10):
        obs, _, _, _, info = env.step(ctrl(obs))
        ctrl.observe(info)
    assert ctrl.model.adapted and np.all(np.isfinite(info["applied_torque"]))
    assert adaptive_controller(env, learner, shots=3).model.shots == 3
