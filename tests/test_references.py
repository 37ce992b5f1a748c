"""Reference families: exact derivatives, seeded draws, motions beyond the training family, and a
user's own reference checked like the built-in ones."""

import gymnasium as gym
import numpy as np
import pytest

from tldr_gym.envs.reference import REFERENCE_FAMILIES, ChirpSpec, MinimumJerkSpec, ReferenceSpec, reference_family

ENV = "tldr_gym/TwoLinkArm-v0"


@pytest.mark.parametrize("name", list(REFERENCE_FAMILIES))
def test_derivatives_are_exact_and_draws_seeded(name):
    family = reference_family(name, ReferenceSpec())
    ref = family.sample(np.random.default_rng(0), 2)
    t = np.linspace(0.0, 12.0, 24001)
    table = ref(t)
    assert table.shape == (len(t), 3, 2) and np.all(np.isfinite(table))
    h = t[1] - t[0]
    for k in (0, 1):  # central differences of angle and velocity against velocity and acceleration
        fd = (table[2:, k] - table[:-2, k]) / (2 * h)
        np.testing.assert_allclose(fd, table[1:-1, k + 1], atol=1e-3 * max(1.0, np.abs(table[:, k + 1]).max()))
    np.testing.assert_array_equal(family.sample(np.random.default_rng(0), 2)(t[:100]), table[:100])


def test_held_out_families_reach_beyond_the_training_family():
    rng = np.random.default_rng(1)
    t = np.arange(1000) * 0.01
    peak = {}
    for name in REFERENCE_FAMILIES:
        family = reference_family(name, gym.make(ENV).unwrapped.default_reference)
        peak[name] = np.median([np.abs(family.sample(rng, 2)(t)[:, 2]).max() for _ in range(20)])
    assert all(peak[n] > 1.5 * peak["sinusoids"] for n in ("fast_sinusoids", "min_jerk", "chirp")), peak


def test_minimum_jerk_moves_rest_at_their_targets():
    ref = MinimumJerkSpec().sample(np.random.default_rng(2), 1)
    at = ref(ref.times[:5])
    np.testing.assert_allclose(at[:, 0, 0], ref.targets[:5, 0], atol=1e-12)
    np.testing.assert_allclose(at[:, 1:], 0.0, atol=1e-12)


def test_the_chirp_sweeps_up():
    ref = ChirpSpec().sample(np.random.default_rng(3), 1)
    t = np.arange(1000) * 0.01
    q = ref(t)[:, 0, 0] - ref.centre[0]
    crossings = np.flatnonzero(np.diff(np.sign(q)) != 0)
    assert np.diff(crossings)[-3:].mean() < 0.5 * np.diff(crossings)[:3].mean()


@pytest.mark.parametrize("name", list(REFERENCE_FAMILIES))
def test_envs_track_every_family_with_the_true_model(name):
    from tldr_gym.evaluation.loop import rollout
    from tldr_gym.policies.methods import make_policy

    env = gym.make(ENV, split="test", reference=name)
    rmse = []
    for seed in range(4):
        ep = rollout(env, make_policy("oracle", env), seed=seed, max_steps=600)
        assert not ep.diverged
        rmse.append(np.sqrt(np.mean(ep["tracking_error"][400:] ** 2)))
    # the held-out families can ask for more than the actuators give (fast_sinusoids saturates the
    # arm's torques on 12% of the steps of one episode in four): the median episode tracks
    assert np.median(rmse) < 1e-3


def test_a_user_reference_is_tracked_and_checked():
    def circle(t):
        t = np.asarray(t, dtype=np.float64)
        q = np.stack([0.3 * np.sin(t), 0.3 * np.cos(t)], -1)
        qd = np.stack([0.3 * np.cos(t), -0.3 * np.sin(t)], -1)
        return np.stack([q, qd, -q], -2)

    env = gym.make(ENV, reference=circle)
    _, info = env.reset(seed=0)
    np.testing.assert_allclose(info["reference"], circle(0.0))
    with pytest.raises(ValueError, match=r"shape t.shape \+ \(3, 2\)"):
        gym.make(ENV, reference=lambda t: np.zeros((len(np.atleast_1d(t)), 3))).reset(seed=0)
    with pytest.raises(ValueError, match="not finite at t = 0.5"):
        gym.make(ENV, reference=lambda t: circle(t) / (np.asarray(t)[..., None, None] != 0.5)).reset(seed=0)
    with pytest.raises(ValueError, match="exceeds the env's max_velocity = 50"):
        gym.make(ENV, reference=lambda t: 300 * circle(t)).reset(seed=0)
    with pytest.raises(ValueError, match="valid families are sinusoids, fast_sinusoids, min_jerk, chirp"):
        gym.make(ENV, reference="zigzag")
    with pytest.raises(ValueError, match="expected None, a family name"):
        gym.make(ENV, reference=42)


def test_evaluate_runs_a_held_out_family_and_refuses_an_unknown_one(tmp_path, capsys):
    from tldr_gym.cli import main

    assert (
        main(
            [
                "evaluate",
                "--env",
                ENV,
                "--methods",
                "oracle",
                "nominal",
                "--episodes",
                "1",
                "--reference",
                "min_jerk",
                "--jobs",
                "1",
                "--no-progress",
                "--out",
                str(tmp_path / "ev"),
            ]
        )
        == 0
    )
    assert "min_jerk references" in capsys.readouterr().out
    out = tmp_path / "never"
    assert main(["evaluate", "--env", ENV, "--methods", "oracle", "--reference", "zigzag", "--out", str(out)]) == 2
    assert "valid families are sinusoids, fast_sinusoids, min_jerk, chirp" in capsys.readouterr().err
    assert not out.exists()
