"""Benchmark metrics: steady and transient errors, closed-loop torque error, bootstrap intervals,
the oracle as the floor."""

import json

import numpy as np
import pytest

from tldr_gym.evaluation import EvaluateConfig, evaluate
from tldr_gym.evaluation.metrics import episode_metrics
from tldr_gym.evaluation.report import below_the_oracle, bootstrap_ci, markdown_table, summarise

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")


def test_steady_and_transient_errors_split_the_episode():
    e = np.concatenate([np.full(200, 0.1), np.full(300, 0.01), np.full(500, 0.001)])[:, None]
    m = episode_metrics(e, np.ones((1000, 1)), shots=3, n_steps=1000, dt=0.01)
    assert m["transient_rmse"] == pytest.approx(0.1)  # the first 2 s
    assert m["steady_rmse"] == pytest.approx(0.001)  # the second half
    assert m["max_error"] == pytest.approx(0.01)  # after the transient
    assert m["rmse"] > m["steady_rmse"] and m["effort"] == pytest.approx(1.0)
    short = episode_metrics(e[:600], np.ones((600, 1)), shots=3, n_steps=1000)  # diverged at step 600
    assert short["steady_rmse"] > 1.0  # the missing steps count as pi


def test_bootstrap_interval_is_seeded_and_holds_the_median():
    rng = np.random.default_rng(1)
    v = rng.lognormal(size=20)
    lo, hi = bootstrap_ci(v)
    assert lo <= np.median(v) <= hi and lo < hi
    assert bootstrap_ci(v) == [lo, hi]
    assert bootstrap_ci([2.0] * 5) == [2.0, 2.0]


def test_the_interval_over_training_seeds_resamples_seeds_then_episodes():
    """Three seeds that agree within each seed but not between them: the hierarchical interval
    spans the seeds' spread; treating the 60 episodes as one pool understates it."""
    rng = np.random.default_rng(2)
    values = np.concatenate([level * (1 + 0.01 * rng.standard_normal(20)) for level in (1.0, 2.0, 4.0)])
    seeds = [s for s in range(3) for _ in range(20)]
    lo, hi = bootstrap_ci(values, groups=seeds)
    flat_lo, flat_hi = bootstrap_ci(values)
    assert lo <= np.median(values) <= hi
    assert lo < 1.1 and hi > 3.5  # a resample of seeds can be all seed 0 or all seed 2
    assert hi - lo > 2 * (flat_hi - flat_lo)
    assert bootstrap_ci(values, groups=[0] * 60) == [flat_lo, flat_hi]  # one group: the plain bootstrap
    rows = [{"method": "m", "rmse": v, "steady_rmse": v, "training_seed": s} for v, s in zip(values, seeds)]
    (row,) = summarise(rows, ["m"])
    assert row["seeds"] == 3 and row["steady_rmse_ci95"] == [lo, hi]


def test_a_method_below_the_oracle_beyond_its_interval_is_flagged():
    def rows(method, values):
        return [{"method": method, "rmse": v, "steady_rmse": v, "episode": i} for i, v in enumerate(values)]

    summary = summarise(
        rows("oracle", [1e-3, 1.1e-3, 0.9e-3, 1.05e-3])
        + rows("magic", [1e-5, 1.2e-5, 0.8e-5, 1e-5])
        + rows("fair", [1e-3, 2e-3, 3e-3, 1.5e-3]),
        ["oracle", "magic", "fair"],
    )
    flags = below_the_oracle(summary)
    assert len(flags) == 1 and flags[0].startswith("magic")
    table = markdown_table(summary)
    assert "| magic | 4 | **1.00e-05" in table  # the best steady error is bold, whoever it is


def test_evaluate_reports_steady_errors_intervals_and_the_models_torque_error(tmp_path):
    doc = evaluate(
        EvaluateConfig(
            "tldr_gym/TwoLinkArm-v0",
            ["oracle", "nominal", "regressor"],
            str(tmp_path / "ev"),
            episodes=3,
            n_jobs=1,
            progress=False,
        )
    )
    s = {row["method"]: row for row in doc["summary"]}
    for m in ("oracle", "nominal", "regressor"):
        lo, hi = s[m]["steady_rmse_ci95"]
        assert lo <= s[m]["median_steady_rmse"] <= hi
    for m in ("oracle", "regressor"):  # an exact model's error is the start-up transient
        assert s[m]["median_transient_rmse"] > 100 * s[m]["median_steady_rmse"]
    # the true model predicts the simulator's torques exactly; the nominal model does not
    assert s["oracle"]["median_torque_error"] < 1e-9
    assert s["nominal"]["median_torque_error"] > 1e-2
    assert s["regressor"]["median_torque_error"] < 0.1 * s["nominal"]["median_torque_error"]
    assert s["oracle"]["median_steady_rmse"] < s["nominal"]["median_steady_rmse"]
    assert doc["below_the_oracle"] == []
    assert json.loads((tmp_path / "ev" / "tracking.json").read_text())["below_the_oracle"] == []
    assert "median steady RMSE (rad) [95% CI]" in (tmp_path / "ev" / "tracking.md").read_text()


def test_episodes_can_start_on_the_reference(tmp_path):
    import gymnasium as gym

    on = gym.make("tldr_gym/TwoLinkArm-v0", split="test", start_noise=0.0)
    off = gym.make("tldr_gym/TwoLinkArm-v0", split="test")
    _, info_on = on.reset(seed=3)
    _, info_off = off.reset(seed=3)
    assert info_on["params"] == info_off["params"]  # the same draws: only the start offset differs
    np.testing.assert_array_equal(on.unwrapped.state[0], info_on["reference"][0])
    with pytest.raises(ValueError, match="start_noise"):
        gym.make("tldr_gym/TwoLinkArm-v0", start_noise=-1.0)
    doc = evaluate(
        EvaluateConfig(
            "tldr_gym/TwoLinkArm-v0",
            ["oracle"],
            str(tmp_path / "ev"),
            episodes=2,
            n_jobs=1,
            progress=False,
            start_on_reference=True,
        )
    )
    ref = evaluate(
        EvaluateConfig(
            "tldr_gym/TwoLinkArm-v0", ["oracle"], str(tmp_path / "ev0"), episodes=2, n_jobs=1, progress=False
        )
    )
    # without the start-up transient the true model tracks to the sampling floor from the start
    assert doc["summary"][0]["median_transient_rmse"] < 0.05 * ref["summary"][0]["median_transient_rmse"]
