"""Identification of task-linear models (the paper's Section 4): exact models recover P and the
physical parameters to round-off with s = r known tasks; bad settings are refused."""

import json

import numpy as np
import pytest

from tldr_gym import pretrained
from tldr_gym.cli import main
from tldr_gym.meta.base import TaskData
from tldr_gym.meta.identify import choose_known_tasks, identify, known_task_count
from tldr_gym.meta.tasks import grid_tasks
from tldr_gym.physics import arm
from tldr_gym.training.identification import (
    EnvIdentifyConfig,
    check_config,
    identify_env,
    reference_parameters,
    task_linear_methods,
)


class _Adapted:
    def __init__(self, model, w):
        self.model, self.weights = model, w

    def predict(self, x):
        return self.model.features(x) @ self.weights


class ExactModel:
    """The true features through a linear map, ``V(x) = V*(x) A`` with ``A`` (r, k) of full row
    rank: a task-linear model that is exact, its training weights ``A^+ w*``."""

    def __init__(self, system, A, tasks):
        self.system, self.A = system, A
        self.train_weights = np.stack([np.linalg.pinv(A) @ t.true_weights for t in tasks])

    @property
    def rank(self):
        return self.A.shape[1]

    def features(self, x):
        return self.system.features(x) @ self.A

    def adapt(self, x, y):
        V = self.features(x).reshape(-1, self.rank)
        w, *_ = np.linalg.lstsq(V, y.reshape(-1), rcond=None)
        return _Adapted(self, w)


def _arm_tasks(n_tasks, seed):
    system = arm(damping=True)  # the TwoLinkArm-v0 model: r = 7
    return system, grid_tasks("arm", "train", n_tasks=n_tasks, n_points=60, seed=seed, damping=True)


@pytest.mark.numeric  # lstsq: LAPACK/BLAS kernels
@pytest.mark.parametrize("k", [7, 14])
def test_an_exact_model_recovers_p_and_the_parameters_from_s_equal_r(k):
    system, train = _arm_tasks(20, seed=0)
    _, test = _arm_tasks(3, seed=1)
    A = np.random.default_rng(k).normal(size=(system.rank, k))
    model = ExactModel(system, A, train)
    x_test = np.concatenate([t.x for t in test])
    ident = identify(
        model, system, train, x_test, known_tasks="r", seed=3, x_train=np.concatenate([t.x for t in train])
    )
    assert ident.n_known == system.rank == 7
    assert ident.feature_error < 1e-8
    assert ident.parameter_error < 1e-8 and ident.parameter_error_unknown < 1e-8
    assert ident.P.shape == (7, 7)
    if k == 7:  # no reduction: w* = A w, so P is the map itself
        # lstsq on exact float64 data with a Gaussian 7 x 7 A (cond ~1e2): error ~eps * cond^2 ~1e-12, 1e-8 has margin
        np.testing.assert_allclose(ident.P, A, atol=1e-8)
    out = identify_env(model, system, train, test, ("r", "all"), draws=3, seed=0, shots=30)
    assert out["target"]["met"] and out["learned_rank"] == k
    for label, res in out["settings"].items():
        assert res["feature_error"]["max"] < 1e-8, label
        for name, err in res["test_relative_error_median"].items():
            assert err["worst_draw"] < 1e-8, (label, name)
    assert ("all_unreduced" in out["settings"]) == (k > 7)
    row = out["settings"]["r"]["per_draw"][0]["test_tasks"][0]
    assert row["true"]["length1"] == test[0].params.length1  # read from the parameters, not the weights
    assert abs(row["identified"]["length1"] - test[0].params.length1) < 1e-8


def test_reference_parameters_come_from_the_physical_parameters():
    system, tasks = _arm_tasks(1, seed=4)
    p = tasks[0].params
    ref = reference_parameters(system, p)
    # the same products and sums in float64, maybe in another order: a few ulps, pytest.approx's 1e-6 is wide
    assert ref["th1"] == pytest.approx(p.inertia1 + p.mass1 * p.com1**2 + p.mass2 * p.length1**2)
    assert ref["th3"] == pytest.approx(p.mass2 * p.length1 * p.com2)
    assert ref["th4"] == pytest.approx(p.mass1 * p.com1 + p.mass2 * p.length1)
    assert (ref["b1"], ref["b2"], ref["length1"]) == (p.damping1, p.damping2, p.length1)


def test_fewer_known_tasks_than_r_are_refused_with_the_number_needed():
    system, train = _arm_tasks(10, seed=0)
    model = ExactModel(system, np.eye(7), train)
    with pytest.raises(ValueError, match=r"at least r = 7 known tasks .* got known_tasks = 6"):
        identify(model, system, train, train[0].x, known_tasks=6)
    with pytest.raises(ValueError, match="valid values are 'r', 'all'"):
        identify(model, system, train, train[0].x, known_tasks="half")
    with pytest.raises(ValueError, match="exceeds the 10 training tasks"):
        identify(model, system, train, train[0].x, known_tasks=11)
    wide = ExactModel(system, np.random.default_rng(0).normal(size=(7, 14)), train)
    with pytest.raises(ValueError, match="need at least 14 known tasks, got 7"):
        identify(wide, system, train, train[0].x, known_tasks="r", reduce=False)
    assert known_task_count("all", 10, 7) == 10 and known_task_count("r", 10, 7) == 7


def test_the_known_tasks_are_drawn_deterministically_from_the_seed():
    a = choose_known_tasks(100, 7, "r", seed=5)
    assert a.tolist() == choose_known_tasks(100, 7, "r", seed=5).tolist()
    assert a.tolist() != choose_known_tasks(100, 7, "r", seed=6).tolist()
    assert len(set(a.tolist())) == 7 and a.tolist() == sorted(a.tolist())
    assert choose_known_tasks(100, 7, "all").tolist() == list(range(100))
    system, train = _arm_tasks(12, seed=0)
    A = np.random.default_rng(1).normal(size=(7, 7))
    noisy = ExactModel(system, A, train)
    noisy.train_weights = noisy.train_weights + 1e-3 * np.random.default_rng(2).normal(size=noisy.train_weights.shape)
    first = identify(noisy, system, train, train[0].x, seed=5)
    again = identify(noisy, system, train, train[0].x, seed=5)
    np.testing.assert_array_equal(first.P, again.P)  # bitwise: same code path and inputs
    assert first.known == tuple(choose_known_tasks(12, 7, "r", seed=5))


def test_bad_env_settings_name_the_valid_values():
    assert "tldr" in task_linear_methods() and "maml" not in task_linear_methods()
    with pytest.raises(ValueError, match="valid envs are"):
        check_config(EnvIdentifyConfig(env_id="tldr_gym/Cartpole-v0"))
    with pytest.raises(ValueError, match="no task-linear model to identify; valid methods are tldr"):
        check_config(EnvIdentifyConfig(method="maml"))
    with pytest.raises(ValueError, match="unknown method 'reptile'; valid methods are"):
        check_config(EnvIdentifyConfig(method="reptile"))
    with pytest.raises(ValueError, match="at least r = 7 known tasks"):
        check_config(EnvIdentifyConfig(known_tasks=(3,)))
    with pytest.raises(ValueError, match="draws = 0 is invalid"):
        check_config(EnvIdentifyConfig(draws=0))
    assert check_config(EnvIdentifyConfig(env_id="Pendulum-v0")) == "tldr_gym/Pendulum-v0"


def test_cli_identifies_the_shipped_pendulum_model(tmp_path, capsys):
    out = tmp_path / "id"
    argv = ["identify", "--env", "tldr_gym/Pendulum-v0", "--test-tasks", "2", "--draws", "2", "--shots", "50"]
    assert main([*argv, "--out", str(out), "--data", str(tmp_path / "data.npz"), "--no-progress"]) == 0
    payload = json.loads((out / "identification.json").read_text())
    wider = payload["learned_rank"] > payload["rank"]  # the shipped model may learn more features than r
    assert set(payload["settings"]) == {"r", "all"} | ({"all_unreduced"} if wider else set())
    assert payload["settings"]["r"]["known_tasks"] == 3 and payload["settings"]["all"]["known_tasks"] == 40
    assert payload["settings"]["r"]["draws"] == 2 and payload["rank"] == 3
    assert payload["learned_rank"] == pretrained.load("Pendulum-v0", "tldr").rank
    # the shipped model identifies the pendulum's inertia and m g l_c to a few percent at worst
    assert payload["settings"]["all"]["test_relative_error_median"]["m_g_com"]["median"] < 0.05
    assert (out / "identification.csv").read_text().startswith("setting,known_tasks")
    assert (out / "identification.png").stat().st_size > 1000
    assert "target: base parameters" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--env", "tldr_gym/Pendulum-v0", "--known-tasks", "2"], "at least r = 3 known tasks"),
        (["--env", "tldr_gym/Pendulum-v0", "--method", "anil"], "valid methods are tldr"),
        (["--env", "tldr_gym/Pendulum-v0", "--set", "steps=3"], "apply to --system"),
        (["--system", "dipole", "--checkpoint", "x"], "--checkpoint applies to --env"),
        (["--system", "dipole", "--known-tasks", "1"], "at least r = 2 known tasks"),
        (["--system", "dipole", "--env", "tldr_gym/Pendulum-v0"], "exactly one of --system"),
        ([], "exactly one of --system"),
    ],
)
def test_cli_identify_refuses_before_leaving_anything_behind(tmp_path, argv, message, capsys):
    out = tmp_path / "never"
    assert main(["identify", *argv, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_identification_needs_the_true_weights():
    system, train = _arm_tasks(8, seed=0)
    model = ExactModel(system, np.eye(7), train)
    blind = [TaskData(t.x, t.y) for t in train]
    with pytest.raises(ValueError, match="true weights"):
        identify(model, system, blind, train[0].x)
