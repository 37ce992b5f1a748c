"""``tldr-gym tune``: the Optuna search over each learner's declared space, its resumable storage,
failed trials, determinism, the validation set's seeds and the tuned-config data files.

Every search here uses the quick data (4 short tasks), the quick space (a few training steps)
and one validation episode of 60 steps: a trial takes a fraction of a second."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import optuna
import pytest

from tldr_gym.cli import main
from tldr_gym.evaluation.harness import SPLIT_SEEDS
from tldr_gym.meta.base import TaskData
from tldr_gym.training.learners import training_spec
from tldr_gym.training.transitions import collect_training_data, load_training_data
from tldr_gym.training.tuned import tuned_config, tuned_path, write_tuned
from tldr_gym.training.tuning import (
    MAX_EPISODES,
    VALIDATION_SEED,
    Choice,
    TuneConfig,
    check_disjoint,
    check_space,
    open_study,
    search_space,
    setup_of,
    suggest,
    tunable_methods,
    tune,
    validation_seeds,
)

ENV = "tldr_gym/Pendulum-v0"


@pytest.fixture(scope="module")
def quick_data(tmp_path_factory) -> Path:
    """The pendulum's quick training data, collected once and copied into each search's DIR."""
    path = tmp_path_factory.mktemp("data") / "training_data.npz"
    collect_training_data(training_spec(ENV, "maml", quick=True)["data"], str(path))
    return path


def _config(out: Path, data: Path, trials: int, method: str = "maml", **kw) -> TuneConfig:
    out.mkdir(parents=True, exist_ok=True)
    for suffix in (".npz", ".json"):
        target = out / f"training_data{suffix}"
        if not target.exists():
            shutil.copy(data.with_suffix(suffix), target)
    kw = {"episodes": 1, "max_steps": 60, "quick": True, "preset": False, "progress": False, **kw}
    return TuneConfig(ENV, method, trials, str(out), **kw)


def _trials(out: Path) -> list[dict[str, str]]:
    with open(out / "trials.csv") as f:
        return list(csv.DictReader(f))


def _params(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k.startswith("param_")} for r in rows]


def test_a_search_writes_the_chosen_config_the_log_and_the_plot(tmp_path, quick_data):
    out = tmp_path / "search"
    best = tune(_config(out, quick_data, 2, preset=True))
    assert json.loads((out / "best.json").read_text()) == json.loads(json.dumps(best))
    assert best["trials"] == {"finished": 2, "complete": 2, "failed": 0, "interrupted": 0}
    assert np.isfinite(best["score"]) and np.isfinite(best["prior_score"])
    assert best["adapting_helps"] == (best["score"] < best["prior_score"])
    assert set(best["params"]) == set(search_space("maml", ENV, quick=True))
    assert best["config"]["hidden"] == [best["params"]["width"]] * 2  # the preset's depth, the trial's width
    assert best["preset"]["config"] == training_spec(ENV, "maml", quick=True)["config"]
    assert np.isfinite(best["preset"]["score"])
    assert best["validation"]["seeds"] == [VALIDATION_SEED] and best["validation"]["shots"] == 3
    assert best["wall_time"]["total"] >= best["wall_time"]["trials"] > 0
    assert set(best["baselines"]) == {"nominal", "oracle"} and all(np.isfinite(list(best["baselines"].values())))
    rows = _trials(out)
    assert [r["state"] for r in rows] == ["COMPLETE", "COMPLETE"]
    assert min(float(r["score"]) for r in rows) == best["score"]
    assert all(float(r["train_time"]) > 0 and float(r["validation_time"]) > 0 for r in rows)
    assert (out / "tuning.png").stat().st_size > 10_000
    # the study's trials hold the per-episode validation numbers of the adapted model and its prior
    study = open_study(_config(out, quick_data, 2, preset=True), best_setup(out))
    attrs = study.trials[0].user_attrs
    assert len(attrs["steady_rmse"]) == len(attrs["prior_steady_rmse"]) == 1


def best_setup(out: Path) -> dict:
    """The setup a search in ``out`` was created with (read back from its storage)."""
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    storage = JournalStorage(JournalFileBackend(str(out / "study.journal")))
    (summary,) = optuna.get_all_study_summaries(storage)
    return summary.user_attrs["setup"]


def test_the_same_seed_samples_the_same_configs_and_another_seed_others(tmp_path, quick_data):
    runs = {}
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        tune(_config(tmp_path / name, quick_data, 3, seed=seed, startup_trials=2))
        runs[name] = _trials(tmp_path / name)
    assert _params(runs["a"]) == _params(runs["b"])
    assert [r["score"] for r in runs["a"]] == [r["score"] for r in runs["b"]]  # training is seeded too
    assert _params(runs["a"]) != _params(runs["c"])


def test_an_interrupted_search_resumes_where_it_stopped(tmp_path, quick_data):
    straight = tmp_path / "straight"
    tune(_config(straight, quick_data, 3, startup_trials=2))

    out = tmp_path / "interrupted"
    cfg = _config(out, quick_data, 1, startup_trials=2)
    tune(cfg)
    first = _trials(out)
    # a process killed in trial 1, after it drew its parameters: the trial stays RUNNING in the storage
    study = open_study(cfg, best_setup(out))
    study.sampler = optuna.samplers.TPESampler(seed=cfg.seed + 1, n_startup_trials=2, multivariate=True)
    killed = suggest(study.ask(), search_space("maml", ENV, quick=True))
    assert study.trials[1].state == optuna.trial.TrialState.RUNNING

    best = tune(_config(out, quick_data, 3, startup_trials=2))
    rows = _trials(out)
    assert rows[0] == first[0]  # finished work is not redone
    assert rows[1]["state"] == "FAIL" and rows[1]["failure"] == "interrupted"
    assert rows[2]["retry_of"] == "1" and _params([rows[2]])[0] == _params([rows[1]])[0]
    assert float(rows[2]["param_inner_lr"]) == killed["inner_lr"]
    assert best["trials"] == {"finished": 3, "complete": 3, "failed": 0, "interrupted": 1}
    # the finished trials are the ones an uninterrupted search ran
    finished = [r for r in rows if r["state"] == "COMPLETE"]
    assert _params(finished) == _params(_trials(straight))
    # rerunning a finished search runs nothing
    again = tune(_config(out, quick_data, 3, startup_trials=2))
    assert len(_trials(out)) == 4 and again["trials"]["finished"] == 3


def test_a_search_with_another_setup_in_the_same_dir_is_refused(tmp_path, quick_data):
    out = tmp_path / "s"
    tune(_config(out, quick_data, 1))
    with pytest.raises(
        ValueError, match=r"another configuration \(validation.seeds = \[300000\] there, \[300000, 300001\]"
    ):
        tune(_config(out, quick_data, 1, episodes=2))


def test_a_diverging_trial_is_recorded_failed_and_the_search_goes_on(tmp_path, quick_data):
    space = {**search_space("maml", ENV, quick=True), "inner_lr": Choice((0.01, 1e8))}
    cfg = _config(tmp_path / "s", quick_data, 2)
    study = open_study(cfg, setup_of(cfg, space))
    study.enqueue_trial({"inner_lr": 1e8})  # a real divergence: the inner SGD steps blow up
    study.enqueue_trial({"inner_lr": 0.01})
    best = tune(cfg, space=space)
    rows = _trials(tmp_path / "s")
    assert [r["state"] for r in rows] == ["FAIL", "COMPLETE"]
    assert "diverged" in rows[0]["failure"]
    assert best["trials"] == {"finished": 2, "complete": 1, "failed": 1, "interrupted": 0}
    assert best["trial"] == 1 and best["params"]["inner_lr"] == 0.01


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"method": "nominal"}, r"'nominal' is not tunable \(not a learned method\); tunable methods are tldr, maml"),
        ({"method": "tldr-rb"}, r"'tldr-rb' is not tunable \(a learned method without a declared search space\)"),
        ({"method": "nope"}, "'nope' is unknown; tunable methods are tldr, maml, anil, coda"),
        ({"env_id": "tldr_gym/Nope-v0"}, "valid envs are tldr_gym/Pendulum-v0"),
        ({"trials": 0}, r"trials = 0 is invalid; valid range is integers >= 1"),
        ({"episodes": 0}, r"episodes = 0 is invalid; valid range is integers in \[1, 100000\]"),
        ({"seed": -1}, "seed = -1 is invalid"),
        ({"max_steps": 1}, r"max_steps = 1 is invalid; valid range is integers >= 2"),
    ],
)
def test_bad_input_is_refused_before_any_work(tmp_path, change, message):
    out = tmp_path / "never"
    values = {"env_id": ENV, "method": "maml", "trials": 2, "out": str(out), **change}
    with pytest.raises(ValueError, match=message):
        tune(TuneConfig(**values))
    assert not out.exists()


def test_the_cli_refuses_bad_input_with_the_valid_choices(tmp_path, capsys):
    out = tmp_path / "never"
    assert main(["tune", "--env", ENV, "--method", "pd", "--trials", "2", "--out", str(out)]) == 2
    assert "tunable methods are tldr, maml, anil, coda" in capsys.readouterr().err
    assert main(["tune", "--env", "Nope", "--method", "maml", "--trials", "2", "--out", str(out)]) == 2
    assert "valid envs are" in capsys.readouterr().err
    argv = ["tune", "--env", ENV, "--method", "maml", "--trials", "2", "--out", str(out), "--quick", "--write-tuned"]
    assert main(argv) == 2
    assert "--write-tuned with --quick" in capsys.readouterr().err
    assert not out.exists()


def test_the_cli_runs_a_search(tmp_path, quick_data, capsys):
    out = tmp_path / "cli"
    _config(out, quick_data, 1)  # the cached data
    argv = ["tune", "--env", ENV, "--method", "tldr", "--trials", "1", "--out", str(out), "--episodes", "1"]
    assert main([*argv, "--max-steps", "60", "--quick", "--no-progress", "--no-preset"]) == 0
    printed = capsys.readouterr().out
    assert "tldr on tldr_gym/Pendulum-v0: 1 trials (0 failed)" in printed and "best trial 0" in printed
    best = json.loads((out / "best.json").read_text())
    assert best["command"].startswith(f"tldr-gym tune --env {ENV} --method tldr --trials 1 --out {out}")
    assert 3 <= best["rank"] <= 6  # TLDR's features range over r to 2r


def test_every_declared_space_names_real_config_fields_with_sane_ranges():
    assert tunable_methods() == ("tldr", "maml", "anil", "coda")
    for env_id, rank in (("tldr_gym/Pendulum-v0", 3), ("tldr_gym/TwoLinkArm-v0", 7)):
        for method in tunable_methods():
            space = search_space(method, env_id)
            check_space(method, space)
            assert "width" in space and "steps" in space
        assert search_space("coda", env_id)["rank"].high == 2 * rank
        assert search_space("tldr", env_id)["rank"].low == rank
    maml = search_space("maml", ENV)
    assert maml["inner_lr"].log and maml["first_order"] == Choice((False, True))
    with pytest.raises(ValueError, match="'hiden' is invalid for maml"):
        check_space("maml", {"hiden": Choice((8,))})
    with pytest.raises(ValueError, match="'rank' is invalid for maml"):
        check_space("maml", {"rank": Choice((3,))})


def test_validation_seeds_are_disjoint_from_the_test_and_ood_seeds():
    seeds = set(validation_seeds(MAX_EPISODES))
    assert min(seeds) == VALIDATION_SEED
    for split in ("test", "ood", "train"):
        assert not seeds & {SPLIT_SEEDS[split] + i for i in range(MAX_EPISODES)}


def test_validation_episodes_are_not_training_tasks(quick_data):
    tasks = load_training_data(quick_data)
    check_disjoint(ENV, validation_seeds(5), tasks)  # the benchmark's data and the validation set
    import gymnasium as gym

    env = gym.make(ENV, split="train")
    _, info = env.reset(seed=VALIDATION_SEED + 2)
    env.close()
    clash = TaskData(tasks[0].x, tasks[0].y, np.asarray(info["true_weights"]))
    with pytest.raises(ValueError, match="validation episode seed 300002 .* training task"):
        check_disjoint(ENV, validation_seeds(5), [*tasks, clash])


def test_tuned_configs_are_written_and_read_back(tmp_path, quick_data):
    best = tune(_config(tmp_path / "s", quick_data, 1))
    root = tmp_path / "tuned"
    assert tuned_config(ENV, "maml", root=root) is None
    path = write_tuned(best, root=root)
    assert path == tuned_path(ENV, "maml", root=root) == root / "Pendulum-v0" / "maml.json"
    tuned = tuned_config(ENV, "maml", root=root)
    assert tuned is not None and (tuned["rank"], tuned["config"]) == (best["rank"], best["config"])
    path.write_text(json.dumps({**tuned, "config": {**tuned["config"], "inner_lr": -1.0}}))
    with pytest.raises(ValueError, match="maml.json is invalid: inner_lr = -1.0"):
        tuned_config(ENV, "maml", root=root)
    with pytest.raises(ValueError, match="unknown method 'nope'"):
        tuned_config(ENV, "nope")


def test_the_shipped_tuned_configs_load():
    from tldr_gym.envs import env_ids

    for env_id in env_ids():
        for method in tunable_methods():
            tuned = tuned_config(env_id, method)
            assert tuned is None or tuned["env_id"] == env_id


def test_the_cli_lists_tune_and_takes_its_defaults_from_the_config(capsys):
    from tldr_gym.cli import build_parser
    from tldr_gym.cli.options import field_default

    with pytest.raises(SystemExit):
        main(["--help"])
    assert "tune" in capsys.readouterr().out
    args = build_parser().parse_args(["tune", "--env", ENV, "--method", "maml", "--trials", "3", "--out", "x"])
    for name in ("episodes", "seed", "startup_trials", "max_steps", "quick", "preset"):
        assert getattr(args, name) == field_default(TuneConfig, name), name


def test_training_specs_take_the_shipped_tuned_config_only_where_it_beat_the_preset():
    from tldr_gym.meta.registry import learner_preset
    from tldr_gym.training.learners import training_spec
    from tldr_gym.training.tuned import tuned_config

    better = tuned_config("tldr_gym/Pendulum-v0", "maml")
    assert better is not None and better["better_than_preset"]
    spec = training_spec("tldr_gym/Pendulum-v0", "maml")
    assert spec["tuned"]["command"] == better["command"] and spec["tuned"]["score"] == better["score"]
    assert spec["config"]["inner_lr"] == better["config"]["inner_lr"]
    preset = training_spec("tldr_gym/Pendulum-v0", "maml", tuned=False)
    rank, config = learner_preset("maml", "tldr_gym/Pendulum-v0")
    assert "tuned" not in preset and preset["config"]["hidden"] == list(config["hidden"])
    assert preset["config"] != spec["config"]
    assert "tuned" not in training_spec("tldr_gym/Pendulum-v0", "maml", quick=True)

    worse = tuned_config("tldr_gym/TwoLinkArm-v0", "anil")
    assert worse is not None and not worse["better_than_preset"]
    assert training_spec("tldr_gym/TwoLinkArm-v0", "anil") == training_spec(
        "tldr_gym/TwoLinkArm-v0", "anil", tuned=False
    )


@pytest.mark.parametrize("newline", [False, True], ids=["torn", "torn-with-newline"])
def test_a_torn_last_journal_line_is_recovered(tmp_path, quick_data, newline):
    """A crash mid-append leaves the journal's last line cut short: the search resumes from the
    record before it (Optuna used to fail with "Expecting ':' delimiter", no file named)."""
    out = tmp_path / "s"
    tune(_config(out, quick_data, 1))
    journal = out / "study.journal"
    data = journal.read_bytes()
    last = data.rstrip(b"\n").rfind(b"\n") + 1
    journal.write_bytes(data[: last + 30] + (b"\n" if newline else b""))
    with pytest.warns(RuntimeWarning, match=f"{journal}: its last line was cut short"):
        best = tune(_config(out, quick_data, 2))
    assert best["trials"]["finished"] == 2
    rows = _trials(out)  # the cut record (trial 0's end) is lost: that trial counts as interrupted, and reruns
    again = tune(_config(out, quick_data, 2))  # the repaired journal reads back whole: nothing reruns
    assert again["trials"]["finished"] == 2 and _trials(out) == rows


def test_a_journal_damaged_before_its_last_line_names_the_file(tmp_path, quick_data):
    out = tmp_path / "s"
    tune(_config(out, quick_data, 1))
    journal = out / "study.journal"
    lines = journal.read_bytes().split(b"\n")
    lines[1] = lines[1][:20]
    journal.write_bytes(b"\n".join(lines))
    with pytest.raises(ValueError, match=rf"{journal} is damaged at line 2 of \d+ .*--overwrite to start"):
        tune(_config(out, quick_data, 2))


def test_a_second_search_into_the_same_folder_is_refused(tmp_path, quick_data):
    import fcntl

    out = tmp_path / "s"
    cfg = _config(out, quick_data, 1)
    with open(out / "study.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(ValueError, match=f"another tldr-gym tune is running on {out}"):
            tune(cfg)
