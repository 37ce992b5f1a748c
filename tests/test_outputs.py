"""One configuration per output folder: a rerun of another configuration is refused naming what
differs, ``--overwrite`` replaces on purpose and leaves nothing of the old run, the same
configuration resumes or reuses. Real commands on tiny budgets."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from tldr_gym.cli import main
from tldr_gym.outputs import clear, differences, write_json

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")

ENV = "tldr_gym/Pendulum-v0"


def _evaluate(out: Path, *extra: str) -> list[str]:
    return ["evaluate", "--env", ENV, "--episodes", "2", "--jobs", "1", "--no-progress", "--out", str(out), *extra]


def _episodes(out: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((out / "episodes").glob("*.json"))]


def test_evaluate_refuses_another_split_and_overwrite_replaces_it(tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(_evaluate(out, "--methods", "pd", "nominal")) == 0
    before = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    capsys.readouterr()
    assert main(_evaluate(out, "--methods", "pd", "nominal", "--split", "ood")) == 2
    err = capsys.readouterr().err
    assert "tldr-gym evaluate: error: --out" in err
    assert "split = 'test' there, 'ood' here" in err and "--overwrite" in err
    assert {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before  # nothing touched
    # --overwrite: the ood run alone, no test-split record left in the folder
    assert main(_evaluate(out, "--methods", "pd", "--split", "ood", "--overwrite")) == 0
    assert "2 episodes run, 0 reused" in capsys.readouterr().out
    records = _episodes(out)
    assert len(records) == 2 and {r["job"]["split"] for r in records} == {"ood"}
    assert {r["method"] for r in records} == {"pd"}  # the test split's nominal episodes are gone too
    assert json.loads((out / "tracking.json").read_text())["split"] == "ood"
    assert json.loads((out / "config.json").read_text())["split"] == "ood"


def test_evaluate_extends_a_folder_with_methods_and_episodes(tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(_evaluate(out, "--methods", "pd")) == 0
    capsys.readouterr()
    # the same configuration with one more method and one more episode: the pd episodes are reused
    assert main([*_evaluate(out, "--methods", "pd", "nominal"), "--episodes", "3"]) == 0
    assert "4 episodes run, 2 reused" in capsys.readouterr().out
    assert {r["method"] for r in json.loads((out / "tracking.json").read_text())["results"]} == {"pd", "nominal"}


def test_evaluate_refuses_a_folder_of_another_command(tmp_path, capsys):
    out = tmp_path / "ev"
    out.mkdir()
    write_json(out / "config.json", {"format": "tldr-gym-meta/2", "method": "tldr"})
    assert main(_evaluate(out, "--methods", "pd")) == 2
    assert "holds a config.json that is not an evaluate run's" in capsys.readouterr().err


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_train_refuses_another_method_in_a_checkpoint_folder(tmp_path, capsys):
    out = tmp_path / "ck"
    base = ["train", "--system", "dipole", "--steps", "2", "--no-progress", "--out", str(out)]
    tldr = [*base, "--method", "tldr", "--set", "lbfgs_steps=0"]
    assert main(tldr) == 0
    held = _digest(out / "model.safetensors")
    capsys.readouterr()
    assert main([*base, "--method", "maml"]) == 2
    err = capsys.readouterr().err
    assert "tldr-gym train: error:" in err and "method = 'tldr' there, 'maml' here" in err and "--overwrite" in err
    assert "config." not in err  # the method differs: its config fields are only counted
    assert _digest(out / "model.safetensors") == held
    # the same command reuses the checkpoint; another config of the same method is refused naming the field
    assert main(tldr) == 0
    assert "reused" in capsys.readouterr().out and _digest(out / "model.safetensors") == held
    assert main([*base, "--method", "tldr", "--set", "lbfgs_steps=1"]) == 2
    assert "config.lbfgs_steps = 0 there, 1 here" in capsys.readouterr().err
    assert main([*base, "--method", "maml", "--overwrite"]) == 0
    assert json.loads((out / "config.json").read_text())["method"] == "maml"


def test_tune_refuses_results_without_their_study_and_another_method(tmp_path, capsys):
    from tldr_gym.training.learners import training_spec
    from tldr_gym.training.transitions import collect_training_data

    out = tmp_path / "t"
    collect_training_data(training_spec(ENV, "maml", quick=True)["data"], str(out / "training_data.npz"))
    base = ["tune", "--env", ENV, "--episodes", "1", "--max-steps", "60", "--quick", "--no-preset", "--no-progress"]
    base += ["--out", str(out)]
    assert main([*base, "--method", "maml", "--trials", "2"]) == 0
    capsys.readouterr()
    # another method's search in the same directory would replace best.json: refused
    assert main([*base, "--method", "anil", "--trials", "1"]) == 2
    assert "method = 'maml' there, 'anil' here" in capsys.readouterr().err
    # the committed case: best.json, trials.csv and tuning.png without the journal cannot be resumed
    (out / "study.journal").unlink()
    best = (out / "best.json").read_bytes()
    assert main([*base, "--method", "maml", "--trials", "1"]) == 2
    err = capsys.readouterr().err
    assert "but not its study (study.journal)" in err and "trials = 2 there, 1 here" in err and "--overwrite" in err
    assert (out / "best.json").read_bytes() == best
    assert main([*base, "--method", "maml", "--trials", "1", "--overwrite"]) == 0
    assert json.loads((out / "best.json").read_text())["trials"]["finished"] == 1
    assert (out / "training_data.npz").is_file()  # the data cache is kept


def test_fewshot_refuses_another_seed(tmp_path, capsys):
    out = tmp_path / "f"
    base = ["fewshot", "--system", "dipole", "--methods", "tldr", "--steps", "2", "--shots", "2", "--draws", "1"]
    base += ["--set", "tldr.lbfgs_steps=0", "--no-progress", "--out", str(out)]
    assert main(base) == 0
    capsys.readouterr()
    assert main([*base, "--seed", "1"]) == 2
    assert "seed = 0 there, 1 here" in capsys.readouterr().err
    assert main([*base, "--seed", "1", "--overwrite"]) == 0
    assert json.loads((out / "fewshot.json").read_text())["fewshot_config"]["seed"] == 1


def test_differences_and_clear(tmp_path):
    held = {"split": "test", "config": {"lr": 0.01, "steps": 5}, "gone": 1}
    wanted = {"split": "ood", "config": {"lr": 0.01, "steps": 6}}
    assert differences(held, wanted) == [
        "split = 'test' there, 'ood' here",
        "config.steps = 5 there, 6 here",
        "gone = 1 there, None here",
    ]
    assert differences({"k": (1, 2)}, {"k": [1, 2]}) == []  # as JSON holds them
    (tmp_path / "episodes").mkdir()
    (tmp_path / "episodes" / "a.json").write_text("{}")
    (tmp_path / "mine.txt").write_text("kept")
    (tmp_path / "steady_by_family-ideal.png").write_text("x")
    assert sorted(clear(tmp_path, ("episodes", "steady_by_family-*.png", "absent.json"))) == [
        "episodes",
        "steady_by_family-ideal.png",
    ]
    assert [p.name for p in tmp_path.iterdir()] == ["mine.txt"]


def test_train_rl_reuses_the_same_config_and_refuses_another(tmp_path, capsys):
    out = tmp_path / "sac"
    argv = ["train-rl", "--env", ENV, "--algo", "sac", "--steps", "64", "--no-progress", "--out", str(out)]
    assert main(argv) == 0
    held = _digest(out / "policy.safetensors")
    capsys.readouterr()
    assert main(argv) == 0
    assert "reused" in capsys.readouterr().out and _digest(out / "policy.safetensors") == held
    assert main([*argv, "--history", "4"]) == 2
    assert "history = 8 there, 4 here" in capsys.readouterr().err
    assert _digest(out / "policy.safetensors") == held
