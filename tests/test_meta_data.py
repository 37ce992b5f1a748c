"""Task data, identification and the command line on tiny budgets."""

import json

import numpy as np
import pytest

from tldr_gym.cli import main
from tldr_gym.meta import make_learner
from tldr_gym.meta.identify import fit_linear_map, identify, identify_task, physical_parameters
from tldr_gym.meta.tasks import experiment_system, grid_tasks


@pytest.mark.parametrize("system", ["dipole", "pendulum", "acrobot", "arm"])
def test_grid_tasks_are_exact_and_seeded(system):
    tasks = grid_tasks(system, "train", n_points=64, seed=3)
    sys_ = experiment_system(system)
    assert len(tasks) == {"dipole": 9, "pendulum": 9, "acrobot": 9, "arm": 8}[system]
    for t in tasks:
        assert t.x.shape == (64, sys_.input_dim) and t.y.shape == (64, sys_.n_outputs)
        np.testing.assert_allclose(sys_.features(t.x) @ t.true_weights, t.y, atol=1e-12)
    again = grid_tasks(system, "train", n_points=64, seed=3)
    np.testing.assert_array_equal(tasks[-1].y, again[-1].y)


def test_paper_ranks():
    assert [experiment_system(s).rank for s in ("dipole", "pendulum", "acrobot", "arm")] == [2, 3, 3, 5]
    assert grid_tasks("acrobot", "train", n_points=4, rows="both")[0].y.shape == (4, 2)


def test_grid_tasks_bad_input():
    with pytest.raises(ValueError, match="valid systems"):
        grid_tasks("cartpole")
    with pytest.raises(ValueError, match="valid splits"):
        grid_tasks("dipole", "validation")
    with pytest.raises(ValueError, match="square"):
        grid_tasks("dipole", n_points=50)
    with pytest.raises(ValueError, match="rows"):
        grid_tasks("acrobot", rows="shoulder")


def test_fit_linear_map_recovers_a_known_map():
    rng = np.random.default_rng(0)
    W = rng.normal(size=(9, 3))
    P = rng.normal(size=(3, 3))
    np.testing.assert_allclose(fit_linear_map(W, W @ P.T), P, atol=1e-12)
    with pytest.raises(ValueError, match="s >= r"):
        fit_linear_map(W[:2], (W @ P.T)[:2])


def test_identification_on_the_pendulum_improves_with_training():
    train = grid_tasks("pendulum", "train", n_points=200)
    system = experiment_system("pendulum")
    x = np.concatenate([t.x for t in train])
    errors = []
    for steps in (20, 1500):
        learner = make_learner("tldr", 4, 1, 3, steps=steps, hidden=(16, 16)).meta_train(train)
        errors.append(identify(learner, system, train, x, known_tasks="all"))
    assert errors[1].feature_error < errors[0].feature_error
    assert errors[1].parameter_error < errors[0].parameter_error
    assert errors[1].parameter_error < 0.05
    # the paper's s = r: P interpolates the r known tasks, the other six are held out
    at_r = identify(learner, system, train, x, seed=1)
    assert at_r.n_known == 3 and at_r.parameter_error_known < 1e-9
    assert at_r.parameter_error_unknown is not None and at_r.parameter_error_unknown < 0.1
    assert errors[1].known == tuple(range(9)) and errors[1].parameter_error_unknown is None
    test = grid_tasks("pendulum", "test", n_tasks=1, n_points=50, seed=5)[0]
    w = identify_task(learner, errors[1], test.x, test.y)
    np.testing.assert_allclose(w, identify_task(learner, errors[1].P, test.x, test.y))
    named = physical_parameters(system, w)
    assert set(named) >= {"inertia_pivot", "m_g_com", "damping"}
    assert abs(named["m_g_com"] - test.true_weights[1]) / test.true_weights[1] < 0.05


def test_cli_rejects_unknown_names_before_work(capsys):
    with pytest.raises(SystemExit):
        main(["fewshot", "--system", "cartpole", "--out", "x"])
    with pytest.raises(SystemExit):
        main(["train", "--system", "dipole", "--method", "reptile", "--out", "x"])
    assert "invalid choice" in capsys.readouterr().err


def test_cli_refuses_a_method_that_does_not_apply_before_work(tmp_path, capsys):
    argv = ["fewshot", "--system", "dipole", "--methods", "tldr", "tldr-rb", "--out", str(tmp_path / "fs")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "tldr-gym fewshot: error: method 'tldr-rb' does not apply to 'dipole'" in err
    assert "the methods that apply to 'dipole' are tldr, maml, anil, coda" in err
    assert not (tmp_path / "fs").exists()


def test_cli_train_fewshot_identify(tmp_path):
    assert (
        main(
            [
                "train",
                "--system",
                "dipole",
                "--method",
                "tldr",
                "--steps",
                "50",
                "--out",
                str(tmp_path / "ck"),
                "--no-progress",
            ]
        )
        == 0
    )
    assert (tmp_path / "ck" / "model.safetensors").is_file()
    assert (
        main(["train", "--system", "dipole", "--method", "tldr", "--set", "hiden=[4]", "--out", str(tmp_path / "bad")])
        == 2
    )
    assert (
        main(
            [
                "fewshot",
                "--system",
                "dipole",
                "--methods",
                "tldr",
                "coda",
                "--shots",
                "1",
                "2",
                "5",
                "--steps",
                "40",
                "--draws",
                "1",
                "--set",
                "tldr.lbfgs_steps=0",
                "--out",
                str(tmp_path / "fs"),
                "--no-progress",
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "fewshot",
                "--system",
                "dipole",
                "--methods",
                "tldr",
                "coda",
                "--set",
                "coda.bogus=1",
                "--out",
                str(tmp_path / "fs2"),
            ]
        )
        == 2
    )
    assert not (tmp_path / "fs2" / "checkpoints").exists()  # rejected before any training
    payload = json.loads((tmp_path / "fs" / "fewshot.json").read_text())
    assert payload["system"] == "dipole"
    rows = payload["results"]
    assert {(r["method"], r["shots"]) for r in rows} == {(m, s) for m in ("tldr", "coda") for s in (1, 2, 5)}
    assert all(r["min"] <= r["median"] <= r["max"] for r in rows)
    assert (tmp_path / "fs" / "fewshot.png").stat().st_size > 1000
    assert (
        main(
            [
                "identify",
                "--system",
                "dipole",
                "--steps",
                "60",
                "--every",
                "20",
                "--set",
                "lbfgs_steps=0",
                "--out",
                str(tmp_path / "id"),
                "--no-progress",
            ]
        )
        == 0
    )
    ident = json.loads((tmp_path / "id" / "identification.json").read_text())
    assert {"feature_error", "parameter_error", "curve"} <= set(ident)
    assert [c["step"] for c in ident["curve"]][:3] == [20, 40, 60]
    # s = r (the paper's setting) heads the report, all nine tasks beside it
    assert ident["known_tasks"] == "r" and len(ident["known"]) == 2
    assert {k: v["known_tasks"] for k, v in ident["by_known_tasks"].items()} == {"r": 2, "all": 9}
    assert ident["feature_error"] == ident["by_known_tasks"]["r"]["feature_error"]
    assert {"feature_error_s_r", "parameter_error_s_all"} <= set(ident["curve"][0])
    assert (tmp_path / "id" / "identification.png").is_file()
