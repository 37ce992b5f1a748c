"""The default benchmark suite end to end on tiny budgets: data once, training, evaluation, reuse."""

import json

import pytest

from tldr_gym.evaluation.suite import ENV_BUDGETS, SuiteConfig, env_config, load_training_data, run_suite


def test_env_budgets_override_only_their_env():
    cfg = SuiteConfig()
    pendulum = env_config(cfg, "tldr_gym/Pendulum-v0")
    assert pendulum.hidden == ENV_BUDGETS["tldr_gym/Pendulum-v0"]["hidden"] != cfg.hidden
    assert env_config(cfg, "tldr_gym/TwoLinkArm-v0") == cfg
    quick = SuiteConfig(quick=True).budgets()
    assert env_config(quick, "tldr_gym/Pendulum-v0") == quick


@pytest.mark.slow
def test_quick_suite_trains_evaluates_and_reuses(tmp_path, capsys):
    cfg = SuiteConfig(out=str(tmp_path), quick=True, envs=("tldr_gym/Pendulum-v0",),
                      methods=("oracle", "nominal", "tldr"), splits=("test",), n_jobs=1)
    run_suite(cfg)
    out = capsys.readouterr().out
    assert "1 training job(s)" in out and "tldr median rmse" in out
    tasks = load_training_data(tmp_path / "data" / "Pendulum-v0.npz")
    assert len(tasks) == 4 and tasks[0].x.shape == (60, 4) and tasks[0].true_weights.shape == (3,)
    summary = json.loads((tmp_path / "summary.json").read_text())["summaries"]["Pendulum-v0/test"]
    assert {row["method"] for row in summary} == {"oracle", "nominal", "tldr"}
    assert all(row["median_rmse"] > 0 for row in summary)
    run_suite(SuiteConfig(**{**cfg.__dict__}))  # a rerun reuses the data, checkpoint and episodes
    assert "0 training job(s)" in capsys.readouterr().out
