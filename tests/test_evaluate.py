"""The evaluate harness: schema, same episodes for every method, resume, joblib, Dask, bad input."""

import json

import numpy as np
import pytest

from tldr_gym.cli import main
from tldr_gym.evaluation import EvaluateConfig, evaluate
from tldr_gym.evaluation.episode import EpisodeJob, run_job
from tldr_gym.evaluation.metrics import episode_metrics

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")

ENV = "tldr_gym/Pendulum-v0"


def small(tmp_path, **kw):
    base = dict(
        env_id=ENV,
        methods=["oracle", "nominal", "pd", "regressor"],
        out=str(tmp_path / "ev"),
        episodes=2,
        n_jobs=1,
        progress=False,
    )
    base.update(kw)
    return EvaluateConfig(**base)


def test_tracking_json_schema_table_and_plots(tmp_path):
    doc = evaluate(small(tmp_path, sweep=[2, 6]))  # next to the main K = r = 3
    out = tmp_path / "ev"
    data = json.loads((out / "tracking.json").read_text())
    assert data["env"] == ENV and data["split"] == "test"
    assert {"method", "episode", "seed", "rmse", "rmse_after_adaptation", "effort", "params"} <= set(data["results"][0])
    assert {s["method"] for s in data["summary"]} == {"oracle", "nominal", "pd", "regressor"}
    assert {"method", "median_rmse", "p90_rmse", "median_rmse_after_adaptation"} <= set(data["summary"][0])
    assert len(data["results"]) == 8
    # same seeded episodes (parameters) for every method
    by_ep = {}
    for r in data["results"]:
        by_ep.setdefault(r["episode"], set()).add(json.dumps(r["params"], sort_keys=True))
    assert all(len(v) == 1 for v in by_ep.values())
    s = {row["method"]: row for row in data["summary"]}
    assert s["oracle"]["median_rmse"] < s["nominal"]["median_rmse"] < s["pd"]["median_rmse"]
    assert {(r["method"], r["shots"]) for r in data["shots_sweep"]} == {("regressor", k) for k in (2, 3, 6)}
    for name in ("tracking.md", "tracking_error.png", "rmse_distribution.png", "shots_sweep.png", "config.json"):
        assert (out / name).stat().st_size > 0
    assert "| oracle | 2 |" in (out / "tracking.md").read_text()
    assert doc["ran"] == 12


def test_rerun_skips_done_episodes_and_redoes_missing_ones(tmp_path):
    first = evaluate(small(tmp_path))
    files = sorted((tmp_path / "ev" / "episodes").glob("*.json"))
    assert len(files) == 8
    files[0].unlink()  # an interrupted sweep
    second = evaluate(small(tmp_path))
    assert second["ran"] == 1 and second["skipped"] == 7
    assert second["summary"] == first["summary"]
    with pytest.raises(ValueError, match=r"\(bandwidth = 5.0 there, 7.0 here\); use another --out, or --overwrite"):
        evaluate(small(tmp_path, bandwidth=7.0))  # another configuration: refused
    third = evaluate(small(tmp_path, bandwidth=7.0, overwrite=True))  # replaced on purpose: nothing reused
    assert third["ran"] == 8


def test_same_seed_same_results_serial_and_joblib(tmp_path):
    a = evaluate(small(tmp_path, out=str(tmp_path / "a"), n_jobs=1))
    b = evaluate(small(tmp_path, out=str(tmp_path / "b"), n_jobs=2))
    key = lambda d: sorted((r["method"], r["episode"], r["rmse"]) for r in d["results"])
    assert key(a) == key(b)


def test_dask_backend_on_a_local_cluster(tmp_path):
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1", dashboard_address=None
    ) as cluster:
        d = evaluate(small(tmp_path, methods=["oracle", "pd"], backend="dask", scheduler=cluster.scheduler_address))
    ref = evaluate(small(tmp_path, methods=["oracle", "pd"], out=str(tmp_path / "ref")))
    assert sorted(r["rmse"] for r in d["results"]) == sorted(r["rmse"] for r in ref["results"])


def test_payload_scenario_is_re_adapted(tmp_path):
    base = dict(env_id="tldr_gym/TwoLinkArm-v0", split="test", episode=0, seed=7, shots=14, scenario="payload")
    rows = {m: run_job(EpisodeJob(method=m, **base)) for m in ("oracle", "nominal", "regressor")}
    assert rows["regressor"]["rmse_after_change"] < 3 * rows["oracle"]["rmse_after_change"] + 1e-3
    assert rows["nominal"]["rmse_after_change"] > 5 * rows["regressor"]["rmse_after_change"]
    none = run_job(EpisodeJob(method="oracle", **{**base, "scenario": "none"}))
    assert none["params"] == rows["oracle"]["params"]  # the episode's initial parameters


def test_metrics_count_a_divergence_as_pi():
    e = np.zeros((10, 1))
    m = episode_metrics(e, np.ones((10, 1)), shots=2, n_steps=20)
    assert m["rmse"] == pytest.approx(np.pi * np.sqrt(0.5))
    assert m["effort"] == pytest.approx(1.0)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--env", "nope", "--methods", "oracle"], "valid envs are"),
        (["--env", ENV, "--methods", "oracle", "magic"], "valid methods are oracle"),
        (["--env", ENV, "--methods", "oracle", "--split", "val"], "valid splits are train, test, ood"),
        (["--env", ENV, "--methods", "oracle", "--scenario", "wind"], "valid scenarios are none, payload"),
        (["--env", ENV, "--methods", "oracle", "--backend", "ray"], "valid backends are"),
        (["--env", ENV, "--methods", "tldr"], "needs --checkpoints"),
        (["--env", ENV, "--methods", "sac", "--checkpoints", "/nonexistent"], "folder /nonexistent does not exist"),
    ],
)
def test_bad_names_fail_before_any_work(tmp_path, argv, message, capsys):
    out = tmp_path / "never"
    assert main(["evaluate", *argv, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_cli_evaluate_prints_the_table(tmp_path, capsys):
    assert (
        main(
            [
                "evaluate",
                "--env",
                "tldr_gym/Acrobot-v0",
                "--methods",
                "oracle",
                "pd",
                "--episodes",
                "1",
                "--out",
                str(tmp_path / "cli"),
                "--jobs",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "| oracle | 1 |" in out and "| pd | 1 |" in out
