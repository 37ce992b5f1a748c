"""The harness's batched path (``batch_size``): per-episode results equal to one job per episode,
resume per episode, the payload scenario, joblib workers, bad input."""

import json

import pytest

from tldr_gym.cli import main
from tldr_gym.evaluation import EvaluateConfig, evaluate
from tldr_gym.evaluation.episode import EpisodeJob, run_batch, run_job
from tldr_gym.evaluation.harness import make_batches

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")

KEYS = ("rmse", "steady_rmse", "rmse_after_adaptation")
EXACT = ("fallbacks", "diverged", "steps", "seed", "params", "shots", "adapted")
# Batched vs one job per episode: different BLAS/Numba kernels (round-off apart), full 1000-step episodes.
# The tracking loops contract (stable error dynamics, converging RLS/adaptation), so the round-off does not
# grow over the episode: measured worst 2.6e-14 (TLDR's trace), 6e-15 on the RMSEs, 0 for PD/MAML and on
# the acrobot's classical methods. An absolute 1e-9 on values ~1e-2..1 leaves 5 orders of margin.
TOL = 1e-9


def config(tmp_path, name, env_id, methods, **kw):
    base = dict(env_id=env_id, methods=methods, out=str(tmp_path / name), episodes=4, n_jobs=1, progress=False)
    base.update(kw)
    return EvaluateConfig(**base)


def by_episode(tmp_path, name):
    out = {}
    for path in (tmp_path / name / "episodes").glob("*.json"):
        r = json.loads(path.read_text())
        out[(r["method"], r["shots"], r["episode"])] = r
    return out


def assert_same(a, b):
    assert a.keys() == b.keys()
    for key, ra in a.items():
        rb = b[key]
        assert set(ra) == set(rb), key
        for k in KEYS:
            assert ra[k] == pytest.approx(rb[k], rel=0, abs=TOL), (key, k)
        for k in EXACT:
            assert ra[k] == rb[k], (key, k)
        assert ra["job"] == rb["job"]
        if "trace" in ra:
            assert ra["trace"] == pytest.approx(rb["trace"], rel=0, abs=TOL)


@pytest.mark.parametrize("env_id", ["tldr_gym/TwoLinkArm-v0", "tldr_gym/Acrobot-v0"])
def test_batches_equal_one_job_per_episode(tmp_path, env_id):
    methods = ["oracle", "regressor", "pd", "nominal", "tldr"]
    single = evaluate(config(tmp_path, "single", env_id, methods, checkpoints="pretrained"))
    batched = evaluate(config(tmp_path, "batched", env_id, methods, checkpoints="pretrained", batch_size=3))
    assert single["ran"] == batched["ran"] == 20
    assert_same(by_episode(tmp_path, "single"), by_episode(tmp_path, "batched"))
    assert [s["median_rmse"] for s in single["summary"]] == pytest.approx(
        [s["median_rmse"] for s in batched["summary"]], rel=0, abs=TOL
    )


def test_maml_in_batches_runs_per_episode_and_matches(tmp_path):
    env_id = "tldr_gym/TwoLinkArm-v0"
    evaluate(config(tmp_path, "single", env_id, ["maml"], checkpoints="pretrained"))
    evaluate(config(tmp_path, "batched", env_id, ["maml"], checkpoints="pretrained", batch_size=3))
    a, b = by_episode(tmp_path, "single"), by_episode(tmp_path, "batched")
    assert_same(a, b)
    # one policy per episode: each episode's own RuntimeWarnings (fallback adaptations), as alone
    assert sum(r["warnings"] for r in a.values()) > 0
    assert {k: (r["warnings"], r["first_warning"]) for k, r in a.items()} == {
        k: (r["warnings"], r["first_warning"]) for k, r in b.items()
    }


def test_payload_in_batches_equals_per_episode(tmp_path):
    env_id = "tldr_gym/TwoLinkArm-v0"
    methods = ["oracle", "regressor", "nominal"]
    evaluate(config(tmp_path, "single", env_id, methods, scenario="payload", episodes=3))
    evaluate(config(tmp_path, "batched", env_id, methods, scenario="payload", episodes=3, batch_size=2))
    a, b = by_episode(tmp_path, "single"), by_episode(tmp_path, "batched")
    assert_same(a, b)
    for key, r in a.items():
        assert b[key]["rmse_after_change"] == pytest.approx(r["rmse_after_change"], rel=0, abs=TOL)


def test_resume_with_batches_runs_only_the_missing_episode(tmp_path):
    cfg = dict(env_id="tldr_gym/Pendulum-v0", methods=["oracle", "regressor"], batch_size=3)
    first = evaluate(config(tmp_path, "ev", **cfg))
    assert first["ran"] == 8
    before = by_episode(tmp_path, "ev")
    gone = tmp_path / "ev" / "episodes" / "regressor_k3_none_ep0002.json"
    assert gone.exists()
    gone.unlink()
    second = evaluate(config(tmp_path, "ev", **cfg))
    assert second["ran"] == 1 and second["skipped"] == 7
    after = by_episode(tmp_path, "ev")
    assert_same(before, after)
    for key, r in before.items():
        if key != ("regressor", 3, 2):
            assert after[key]["wall_time"] == r["wall_time"]  # reused, not rerun


@pytest.mark.numeric  # batched vs per-episode kernels, on a small case (the others take ~30 s each)
def test_batched_result_keys_equal_run_job(tmp_path):
    jobs = [EpisodeJob("tldr_gym/Pendulum-v0", "test", "regressor", i, 100 + i, 3, trace=(i == 0)) for i in range(2)]
    batch = run_batch(jobs)
    for job, r in zip(jobs, batch):
        single = run_job(job)
        assert set(r) == set(single)
        assert r["rmse"] == pytest.approx(single["rmse"], rel=0, abs=TOL)
        assert r["job"] == single["job"] == job.key()
    with pytest.raises(ValueError, match="differ only in episode"):
        run_batch([jobs[0], EpisodeJob("tldr_gym/Pendulum-v0", "test", "oracle", 1, 101, 3)])


def test_make_batches_groups_by_everything_but_the_episode():
    jobs = [EpisodeJob("e", "test", m, i, i, k) for m in ("a", "b") for k in (1, 2) for i in range(5)]
    batches = make_batches(jobs, 2)
    assert [len(b) for b in batches] == [2, 2, 1] * 4
    for b in batches:
        assert len({(j.method, j.shots) for j in b}) == 1


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "3"])
def test_bad_batch_size_refused_before_any_work(tmp_path, bad):
    with pytest.raises(ValueError, match="batch_size"):
        evaluate(config(tmp_path, "ev", "tldr_gym/Pendulum-v0", ["oracle"], batch_size=bad))
    assert not (tmp_path / "ev").exists()


def test_cli_batch_size_zero_refused(tmp_path, capsys):
    argv = ["evaluate", "--env", "tldr_gym/Pendulum-v0", "--methods", "oracle", "--out", str(tmp_path / "ev")]
    assert main([*argv, "--batch-size", "0", "--no-progress"]) != 0
    assert "batch_size = 0 is invalid" in capsys.readouterr().err
    assert not (tmp_path / "ev").exists()


def test_joblib_two_workers_with_batches(tmp_path):
    env_id = "tldr_gym/Pendulum-v0"
    methods = ["oracle", "regressor"]
    evaluate(config(tmp_path, "single", env_id, methods))
    doc = evaluate(config(tmp_path, "batched", env_id, methods, batch_size=2, n_jobs=2))
    assert doc["ran"] == 8
    assert_same(by_episode(tmp_path, "single"), by_episode(tmp_path, "batched"))


def test_dask_batches_on_a_local_cluster(tmp_path):
    from distributed import LocalCluster

    env_id, methods = "tldr_gym/Pendulum-v0", ["oracle", "regressor"]
    with LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1", dashboard_address=None
    ) as cluster:
        d = evaluate(
            config(
                tmp_path,
                "dask",
                env_id,
                methods,
                episodes=3,
                batch_size=2,
                backend="dask",
                scheduler=cluster.scheduler_address,
            )
        )
    assert d["ran"] == 6
    evaluate(config(tmp_path, "single", env_id, methods, episodes=3))
    assert_same(by_episode(tmp_path, "single"), by_episode(tmp_path, "dask"))


def test_suite_batch_size_checked_and_passed_on(tmp_path):
    from tldr_gym.benchmark.suite import SuiteConfig

    with pytest.raises(ValueError, match="batch_size"):
        SuiteConfig(out=str(tmp_path / "b"), batch_size=0).budgets()
    assert main(["benchmark", "--out", str(tmp_path / "b"), "--batch-size", "0"]) != 0
    assert not (tmp_path / "b").exists()
    assert SuiteConfig(batch_size=4).budgets().batch_size == 4
