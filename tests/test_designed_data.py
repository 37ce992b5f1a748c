"""Designed training states (``TrainingDataSpec.designed_states``): drawn over the operating box,
labelled by ``mj_inverse`` on each task's own model, opt-in (every existing spec unchanged)."""

import gymnasium as gym
import numpy as np
import pytest

import tldr_gym  # noqa: F401
from tldr_gym.envs.scenarios import friction_torque
from tldr_gym.training.learners import data_file, training_spec
from tldr_gym.training.transitions import (
    DESIGNED_BOX,
    TrainingDataSpec,
    closed_loop_tasks,
    collect_training_data,
    data_spec,
    designed_states,
    load_training_data,
)

ENVS = ("tldr_gym/Pendulum-v0", "tldr_gym/TwoLinkArm-v0", "tldr_gym/Acrobot-v0")
BOX = tuple(DESIGNED_BOX.values())

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning", "ignore::RuntimeWarning")


@pytest.mark.parametrize("env_id", ENVS)
def test_designed_labels_are_the_true_inverse_dynamics(env_id):
    env = gym.make(env_id, split="test")
    base = env.unwrapped
    env.reset(seed=7)
    x, y = designed_states(base, 40, BOX, np.random.default_rng(0))
    n = base.n_dof
    assert x.shape == (40, 4 * n) and y.shape == (40, n)
    truth = np.einsum("nmr,r->nm", base.system.features(x), base.true_weights)
    assert np.abs(y - truth).max() < 1e-12 * np.abs(truth).max()
    q = np.arctan2(x[:, :n], x[:, n : 2 * n])
    assert np.abs(q).max() <= BOX[0] and np.abs(x[:, 2 * n : 3 * n]).max() <= BOX[1]
    assert np.abs(x[:, 3 * n :]).max() <= BOX[2]
    # the box is covered, not a corner of it
    assert np.abs(x[:, 3 * n :]).max() > 0.5 * BOX[2]


def test_designed_labels_with_friction_are_actuator_torques():
    env = gym.make("tldr_gym/TwoLinkArm-v0", split="train", friction=(0.1, 0.5))
    base = env.unwrapped
    env.reset(seed=3)
    x, y = designed_states(base, 30, BOX, np.random.default_rng(1), base.friction_coef)
    qd = x[:, 4:6]
    truth = np.einsum("nmr,r->nm", base.system.features(x), base.true_weights) - friction_torque(qd, base.friction_coef)
    assert np.abs(y - truth).max() < 1e-12 * np.abs(truth).max()


def test_closed_loop_tasks_append_designed_states_on_each_tasks_model():
    plain = closed_loop_tasks("tldr_gym/TwoLinkArm-v0", 2, 30, seed=4, off_manifold=1.0)
    tasks = closed_loop_tasks("tldr_gym/TwoLinkArm-v0", 2, 30, seed=4, off_manifold=1.0, designed=25)
    again = closed_loop_tasks("tldr_gym/TwoLinkArm-v0", 2, 30, seed=4, off_manifold=1.0, designed=25)
    other = closed_loop_tasks("tldr_gym/TwoLinkArm-v0", 2, 30, seed=5, off_manifold=1.0, designed=25)
    from tldr_gym.physics import two_link

    for p, t, a, o in zip(plain, tasks, again, other):
        # the closed-loop rows are the same with or without designed states (their own stream)
        assert np.array_equal(t.x[: len(p.x)], p.x) and np.array_equal(t.y[: len(p.y)], p.y)
        assert len(t.x) == len(p.x) + 25
        assert np.array_equal(t.x, a.x) and np.array_equal(t.y, a.y)  # same seed, same data
        assert not np.array_equal(t.x[-25:], o.x[-25:])
        xd, yd = t.x[-25:], t.y[-25:]
        truth = np.einsum("nmr,r->nm", two_link.TwoLink().features(xd), t.true_weights)
        assert np.abs(yd - truth).max() < 1e-12 * np.abs(truth).max()


def test_the_designed_states_are_kept_whole_by_the_subsample(tmp_path):
    spec = data_spec("tldr_gym/Pendulum-v0", quick=True, designed_states=15)
    assert spec["designed_states"] == 15 and spec["subsample"] == 1
    spec = {**spec, "subsample": 3}
    collect_training_data(spec, str(tmp_path / "d.npz"))
    tasks = load_training_data(tmp_path / "d.npz")
    full = closed_loop_tasks("tldr_gym/Pendulum-v0", 4, 60, 0, off_manifold=1.0, designed=15)
    for t, f in zip(tasks, full):
        base = f.x[:-15]
        assert np.array_equal(t.x, np.concatenate([base[::3], f.x[-15:]]))


def test_specs_without_designed_states_are_unchanged():
    for env_id in ENVS:
        spec = data_spec(env_id)
        assert not any(k.startswith("designed") for k in spec)
        for method in ("tldr", "maml", "anil", "coda"):
            assert training_spec(env_id, method)["data"] == spec
        rb = training_spec(env_id, "tldr-rb")["data"]
        assert rb["designed_states"] > 0 and rb["n_tasks"] == 40
        assert {k: v for k, v in rb.items() if not k.startswith("designed")} == {**spec, "n_tasks": 40}


def test_data_with_designed_states_live_in_their_own_file(tmp_path):
    shared = tmp_path / "TwoLinkArm-v0.npz"
    assert data_file(shared, data_spec("tldr_gym/TwoLinkArm-v0")) == shared
    rb = training_spec("tldr_gym/TwoLinkArm-v0", "tldr-rb")["data"]
    assert data_file(shared, rb) == tmp_path / f"TwoLinkArm-v0-designed{rb['designed_states']}.npz"


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"designed_states": -1}, r"designed_states = -1 is invalid; valid range is integers >= 0"),
        ({"designed_states": 2.5}, r"designed_states = 2.5 is invalid; valid range is integers >= 0"),
        (
            {"designed_velocity": 0.0},
            r"designed_velocity = 0.0 is invalid; valid range is finite numbers in \(0, inf\)",
        ),
        ({"designed_angle": float("nan")}, r"designed_angle = nan is invalid; valid range is finite numbers in \(0"),
        ({"designed_acceleration": -3}, r"designed_acceleration = -3 is invalid; valid range is finite numbers in"),
    ],
)
def test_bad_designed_values_name_the_value_and_the_valid_range(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TrainingDataSpec(**kwargs)


def test_bad_designed_arguments_are_refused_before_any_work():
    with pytest.raises(ValueError, match=r"designed_states = -2 is invalid"):
        data_spec("tldr_gym/TwoLinkArm-v0", designed_states=-2)
    with pytest.raises(ValueError, match=r"n_tasks = 0 is invalid; valid range is integers >= 1"):
        data_spec("tldr_gym/TwoLinkArm-v0", n_tasks=0)
    with pytest.raises(ValueError, match=r"designed_states = -5 is invalid"):
        closed_loop_tasks("tldr_gym/TwoLinkArm-v0", 1, 10, 0, designed=-5)
    env = gym.make("tldr_gym/Pendulum-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"designed_velocity = -1.0 is invalid"):
        designed_states(env.unwrapped, 3, (1.0, -1.0, 1.0), np.random.default_rng(0))
