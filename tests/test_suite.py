"""The default benchmark suite end to end on tiny budgets: data once, training, evaluation, reuse."""

import json

import pytest

from tldr_gym.benchmark.suite import SuiteConfig, run_suite
from tldr_gym.training.transitions import load_training_data


def test_the_suite_trains_what_train_env_trains():
    """One recipe: the suite's training spec is the env's data spec plus the learner's env preset
    (or the tuned config that beat it: tests/test_tuning.py)."""
    from tldr_gym.meta.registry import learner_preset
    from tldr_gym.training.learners import training_spec
    from tldr_gym.training.transitions import data_spec
    from tldr_gym.training.tuned import tuned_config

    arm = training_spec("tldr_gym/TwoLinkArm-v0", "tldr")  # the tuned arm TLDR did not beat the preset
    assert "tuned" not in arm and arm["rank"] == 14 and arm["config"]["hidden"] == [64, 64]
    assert training_spec("tldr_gym/TwoLinkArm-v0", "maml")["rank"] == 7  # no rank: the env's true rank
    pendulum = training_spec("tldr_gym/Pendulum-v0", "tldr", tuned=False)
    assert pendulum["rank"] == 3 and pendulum["data"] == data_spec("tldr_gym/Pendulum-v0")
    assert pendulum["data"]["n_tasks"] == 40 and arm["data"]["n_tasks"] == 100
    tuned = tuned_config("tldr_gym/Pendulum-v0", "tldr")
    assert tuned is not None and training_spec("tldr_gym/Pendulum-v0", "tldr")["rank"] == tuned["rank"]
    rank, config = learner_preset("coda", "tldr_gym/Acrobot-v0")
    assert training_spec("tldr_gym/Acrobot-v0", "coda", tuned=False)["config"] == {
        k: list(v) if isinstance(v, tuple) else v for k, v in config.items()
    }
    quick = training_spec("tldr_gym/Pendulum-v0", "tldr", quick=True)
    assert quick["quick"] and quick["config"]["steps"] == 30 and quick["data"]["n_tasks"] == 4


@pytest.mark.slow
def test_quick_suite_trains_evaluates_and_reuses(tmp_path, capsys):
    cfg = SuiteConfig(
        out=str(tmp_path),
        quick=True,
        envs=("tldr_gym/Pendulum-v0",),
        methods=("oracle", "nominal", "tldr"),
        splits=("test",),
        n_jobs=1,
    )
    run_suite(cfg)
    out = capsys.readouterr().out
    assert "1 training job(s)" in out and "tldr median rmse" in out
    tasks = load_training_data(tmp_path / "data" / "Pendulum-v0.npz")
    # 60 closed-loop transitions and their 60 off-manifold copies
    assert len(tasks) == 4 and tasks[0].x.shape == (120, 4) and tasks[0].true_weights.shape == (3,)
    doc = json.loads((tmp_path / "summary.json").read_text())
    sweep = doc["shots_sweeps"]["Pendulum-v0/test"]
    assert {(row["method"], row["shots"]) for row in sweep} == {("tldr", 2), ("tldr", 3)}  # K = r = 3 and r/2
    assert (tmp_path / "Pendulum-v0" / "test" / "shots_sweep.png").exists()
    summary = doc["summaries"]["Pendulum-v0/test"]
    assert {row["method"] for row in summary} == {"oracle", "nominal", "tldr"}
    assert all(row["median_rmse"] > 0 for row in summary)
    # quick keeps two reference families: the training one and a held-out one, each its own case
    assert set(doc["summaries"]) == {"Pendulum-v0/test", "Pendulum-v0/test-fast_sinusoids"}
    assert {(r["reference"], r["sensing"], r["scenario"]) for r in doc["rows"]} == {
        ("sinusoids", "ideal", "none"),
        ("fast_sinusoids", "ideal", "none"),
    }
    # the evaluation against its physics: every episode-step it ran, at mj_step's measured cost
    cost = doc["evaluation"]
    n_steps = sum(json.loads(f.read_text())["steps"] for f in tmp_path.glob("Pendulum-v0/**/episodes/*.json"))
    assert cost["episode_steps"] == n_steps > 0 and cost["mj_step_us"]["tldr_gym/Pendulum-v0"] > 0
    assert doc["physics_ratio"] == cost["evaluation_wall_time"] / cost["physics_seconds"] > 1
    run_suite(SuiteConfig(**{**cfg.__dict__}))  # a rerun reuses the data, checkpoint and episodes
    assert "0 training job(s)" in capsys.readouterr().out
    again = json.loads((tmp_path / "summary.json").read_text())
    assert again["evaluation"]["episode_steps"] == 0 and again["physics_ratio"] is None  # nothing simulated


def test_off_manifold_labels_are_mujoco_inverse_dynamics_with_a_nonzero_passive_row():
    import gymnasium as gym
    import numpy as np

    from tldr_gym.training.transitions import closed_loop_tasks, data_spec, off_manifold_labels

    env = gym.make("tldr_gym/Acrobot-v0", split="train")
    env.reset(seed=3)
    xs, ys = [], []
    for t in range(40):
        _, _, _, _, info = env.step(np.array([0.5 * np.sin(t / 4)]))
        xs.append(info["model_input"])
        ys.append(info["joint_torque"])
    x, y = np.array(xs), np.array(ys)
    base = env.unwrapped
    # unperturbed: the env's own transitions, passive torque 0
    _, y0 = off_manifold_labels(base, x, 0.0, np.random.default_rng(0))
    np.testing.assert_allclose(y0, y, atol=1e-10)
    xp, yp = off_manifold_labels(base, x, 1.0, np.random.default_rng(0))
    np.testing.assert_array_equal(xp[:, :6], x[:, :6])
    assert np.all(np.abs(xp[:, 6:] - x[:, 6:]) > 0)
    np.testing.assert_allclose(base.true_features(xp) @ base.true_weights, yp, atol=1e-9)
    assert np.median(np.abs(yp[:, 0])) > 1e-2  # the passive row is seen off the constraint

    tasks = closed_loop_tasks("tldr_gym/Acrobot-v0", 2, 30, seed=0, off_manifold=1.0)
    assert tasks[0].x.shape == (60, 8)
    assert np.all(tasks[0].y[:30, 0] == 0) and np.all(tasks[0].y[30:, 0] != 0)
    for k in (2, 5, 10):  # the suite's subsampling keeps both kinds
        kept = tasks[0].y[::k, 0]
        assert np.any(kept == 0) and np.any(kept != 0)
    assert data_spec("tldr_gym/Acrobot-v0")["off_manifold"] == 1.0


@pytest.mark.slow
def test_training_seeds_are_trained_apart_and_pooled_per_case(tmp_path):
    cfg = SuiteConfig(
        out=str(tmp_path),
        quick=True,
        envs=("tldr_gym/Pendulum-v0",),
        methods=("nominal", "tldr"),
        splits=("test",),
        references=("sinusoids",),
        sweep=(),
        seeds=2,
        n_jobs=1,
    )
    run_suite(cfg)
    first = tmp_path / "checkpoints" / "Pendulum-v0" / "tldr"
    second = tmp_path / "checkpoints" / "seed1" / "Pendulum-v0" / "tldr"
    assert (first / "model.safetensors").read_bytes() != (second / "model.safetensors").read_bytes()
    doc = json.loads((tmp_path / "summary.json").read_text())
    rows = {r["method"]: r for r in doc["rows"]}
    assert rows["tldr"]["seeds"] == 2 and rows["tldr"]["episodes"] == 4  # 2 episodes x 2 seeds
    assert rows["nominal"]["seeds"] == 1 and rows["nominal"]["episodes"] == 2
    assert (tmp_path / "Pendulum-v0" / "test" / "seed1" / "tracking.json").exists()
    from tldr_gym.benchmark.suite import Case, pooled

    realistic = {"table": "**t**", "results": []}
    rows = [{"method": "oracle", "rmse": 1.0, "steady_rmse": 1.0}, {"method": "tldr", "rmse": 0.1, "steady_rmse": 0.1}]
    # no bug check where the oracle is no floor (noisy sensing): as evaluate does
    assert (
        pooled(realistic, rows, ["oracle", "tldr"], 2, Case("e", "test", sensing="realistic"))["below_the_oracle"] == []
    )
    assert pooled(realistic, rows, ["oracle", "tldr"], 2, Case("e", "test"))["below_the_oracle"]
    assert "2 training seeds" in (tmp_path / "summary.md").read_text()


def test_unknown_families_sensing_modes_and_scenarios_are_rejected_before_any_work(tmp_path):
    with pytest.raises(ValueError, match=r"references = \['zigzag'\] is invalid; valid families are sinusoids"):
        run_suite(SuiteConfig(out=str(tmp_path / "s"), references=("zigzag",)))
    with pytest.raises(ValueError, match=r"unknown sensing mode 'noisy'; valid modes are ideal, realistic"):
        run_suite(SuiteConfig(out=str(tmp_path / "s"), sensing=("noisy",)))
    with pytest.raises(ValueError, match=r"scenarios = \['wind'\] is invalid; valid scenarios are"):
        run_suite(SuiteConfig(out=str(tmp_path / "s"), scenarios=("wind",)))
    assert not (tmp_path / "s").exists()


def test_the_suite_cases_name_their_folders_by_what_differs_from_the_defaults():
    from tldr_gym.benchmark.suite import Case, suite_cases

    cfg = SuiteConfig(
        envs=("tldr_gym/TwoLinkArm-v0",), references=("sinusoids", "chirp"), sensing=("ideal", "realistic")
    ).budgets()
    cases = suite_cases(cfg)
    assert [c.label for c in cases] == [
        "TwoLinkArm-v0/test",
        "TwoLinkArm-v0/test-realistic",
        "TwoLinkArm-v0/test-chirp",
        "TwoLinkArm-v0/test-chirp-realistic",
        "TwoLinkArm-v0/ood",
        "TwoLinkArm-v0/ood-realistic",
        "TwoLinkArm-v0/ood-chirp",
        "TwoLinkArm-v0/ood-chirp-realistic",
        "TwoLinkArm-v0/test-payload",
        "TwoLinkArm-v0/test-friction",
        "TwoLinkArm-v0/test-disturbance",
    ]
    assert Case("tldr_gym/Acrobot-v0", "ood", "min_jerk", "realistic").directory == "ood-min_jerk-realistic"


def test_bad_shot_factors_are_rejected_before_any_work(tmp_path):
    with pytest.raises(ValueError, match=r"shots factor 0 is invalid; valid range is \(0, inf\)"):
        run_suite(SuiteConfig(out=str(tmp_path / "s"), shots_per_rank=0))
    assert not (tmp_path / "s").exists()


def test_the_suite_refuses_a_backend_without_its_scheduler(tmp_path):
    with pytest.raises(ValueError, match="backend = 'spark' is invalid; valid backends are joblib, dask, serial"):
        SuiteConfig(out=str(tmp_path), backend="spark").budgets()
    with pytest.raises(ValueError, match="backend dask needs a scheduler address"):
        SuiteConfig(out=str(tmp_path), backend="dask").budgets()
    with pytest.raises(ValueError, match="only it takes one"):
        SuiteConfig(out=str(tmp_path), scheduler="tcp://127.0.0.1:8786").budgets()


@pytest.mark.slow
def test_the_quick_suite_on_a_dask_cluster_equals_the_serial_run(tmp_path):
    from distributed import LocalCluster

    small = dict(quick=True, envs=("tldr_gym/Pendulum-v0",), methods=("oracle", "tldr"), splits=("test",))
    small.update(references=("sinusoids",), sensing=("ideal",), scenarios=())
    with LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1", dashboard_address=None
    ) as cluster:
        on_dask = run_suite(
            SuiteConfig(out=str(tmp_path / "dask"), backend="dask", scheduler=cluster.scheduler_address, **small)
        )
    serial = run_suite(SuiteConfig(out=str(tmp_path / "serial"), backend="serial", **small))
    # the same data, training and episodes, run in a Dask worker or here: the same code on the same inputs
    key = lambda rows: sorted((r["method"], r["median_steady_rmse"]) for r in rows)
    assert key(on_dask["rows"]) == key(serial["rows"])
    assert all(value > 0 for _, value in key(serial["rows"]))
    assert (tmp_path / "dask" / "checkpoints").is_dir()
