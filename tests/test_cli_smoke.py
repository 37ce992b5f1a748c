"""The smoke tier: every ``tldr-gym`` command of the README run end to end, as a user runs it
(the console script of this venv, a fresh process, in a temporary directory), with only its
budget cut to seconds (:data:`TINY`, appended: argparse keeps an option's last value), each
output file checked to exist and to hold what it should. A README command that fails, or a
default path that fails, cannot land again (issue 20: ``tldr-gym paper`` and ``fewshot`` failed
at once for every system on main). Select the tier with ``pytest -m smoke``.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

pytestmark = pytest.mark.smoke

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_commands(text: str) -> list[str]:
    """Every ``tldr-gym`` command of the README's ``bash`` blocks, continuation lines joined and
    comments dropped, in README order."""
    commands = []
    for block in text.split("```bash\n")[1:]:
        joined = block.split("```")[0].replace("\\\n", " ")
        for line in joined.splitlines():
            words = shlex.split(line, comments=True)
            if words and words[0] == "tldr-gym":
                commands.append(shlex.join(words))
    return commands


#: what cuts each subcommand's budget to seconds, appended to the README's command
TINY = {
    "envs": "",
    "pretrained": "",
    "paper": "--quick --no-progress",
    "fewshot": "--shots 1 2 --steps 20 --draws 1 --no-progress",
    "identify --system": "--steps 30 --every 10 --no-progress",
    "identify --env": "--draws 2 --test-tasks 4 --no-progress",
    "train": "--steps 20 --no-progress",
    "tune": "--trials 1 --quick --no-preset --no-progress",
    "train-rl": "--steps 64 --eval-every none --no-progress",
    "evaluate": "--episodes 2 --no-progress",
    "rollout": "--steps 100 --no-progress",
    "benchmark": "--quick --episodes 1 --references sinusoids --sensing ideal --scenarios",
    "import-rl": "",
}

BIN = Path(sys.executable).parent


def _key(command: str) -> str:
    words = shlex.split(command)
    return f"{words[1]} {words[2]}" if words[1] == "identify" else words[1]


def _value(words: list[str], option: str) -> str:
    """The value argparse keeps for ``option``: its last occurrence's."""
    return words[len(words) - 1 - words[::-1].index(option) + 1]


def _values(words: list[str], option: str) -> list[str]:
    i = len(words) - 1 - words[::-1].index(option)
    rest = words[i + 1 :]
    return rest[: next((j for j, w in enumerate(rest) if w.startswith("--")), len(rest))]


COMMANDS = readme_commands(README.read_text())


def _json(path: Path) -> dict:
    assert path.is_file(), f"{path} is missing"
    return json.loads(path.read_text())


def _png(path: Path) -> None:
    assert path.is_file(), f"{path} is missing"
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 2000, f"{path} is no drawn PNG"


def _finite(*values: float) -> None:
    assert all(isinstance(v, (int, float)) and math.isfinite(v) for v in values), values


def _checkpoint(path: Path, method: str) -> dict:
    header = _json(path / "config.json")
    assert header["method"] == method
    assert (path / "model.safetensors").stat().st_size > 100
    return header


def check_pretrained(out: Path, stdout: str, words: list[str]) -> None:
    from tldr_gym import pretrained

    for env_id, method in pretrained.available():
        assert any(env_id in line and f" {method} " in line for line in stdout.splitlines()), (env_id, method)


def check_envs(out: Path, stdout: str, words: list[str]) -> None:
    from tldr_gym.envs import ENV_IDS

    assert all(env_id in stdout for env_id in ENV_IDS) and "ood" in stdout


def check_paper(out: Path, stdout: str, words: list[str]) -> None:
    from tldr_gym.paper.experiments import QUICK_PAPER

    summary = _json(out / "summary.json")
    assert set(summary) == {"dipole", "acrobot"}
    assert "not results" in (out / "summary.md").read_text()
    for system, methods in (("dipole", ["tldr", "maml", "anil", "coda"]), ("acrobot", ["tldr", "tldr-rb"])):
        row = summary[system]
        assert row["quick"] and row["steps"] == QUICK_PAPER["steps"]
        assert set(methods) <= set(row["median_at_r_shots"])  # the default methods: those that apply
        _finite(*row["median_at_r_shots"].values(), row["feature_error"], row["parameter_error"])
        few = _json(out / system / "fewshot.json")
        assert {r["shots"] for r in few["results"]} == set(QUICK_PAPER["shots"])
        assert all(cfg["steps"] == QUICK_PAPER["steps"] for cfg in few["learner_configs"].values())
        assert all(cfg.get("lbfgs_steps", 0) <= QUICK_PAPER["steps"] for cfg in few["learner_configs"].values())
        _png(out / system / "fewshot.png")  # Figure 2
        _png(out / system / "identification.png")  # Figure 3
    _png(out / "dipole" / "figure1.png")  # Figure 1
    assert "tldr-rb" not in _json(out / "dipole" / "fewshot.json")["learner_configs"]
    assert "tldr-rb" in _json(out / "acrobot" / "fewshot.json")["learner_configs"]


def check_fewshot(out: Path, stdout: str, words: list[str]) -> None:
    few = _json(out / "fewshot.json")
    assert few["fewshot_config"]["methods"] == ["tldr", "maml", "anil", "coda"]
    assert few["learner_configs"]["tldr"]["lbfgs_steps"] == 20  # --steps caps L-BFGS (3000 in the preset)
    rows = few["results"]
    assert {(r["method"], r["shots"]) for r in rows} == {
        (m, s) for m in ("tldr", "maml", "anil", "coda") for s in (1, 2)
    }
    assert all(r["min"] <= r["median"] <= r["max"] for r in rows)
    assert (out / "fewshot.csv").read_text().startswith("method,shots,min,median,max")
    _png(out / "fewshot.png")
    _png(out / "figure1.png")


def check_identify(out: Path, stdout: str, words: list[str]) -> None:
    ident = _json(out / "identification.json")
    assert [c["step"] for c in ident["curve"]][:3] == [10, 20, 30]
    assert ident["learner_config"]["lbfgs_steps"] == 30  # the identification preset's 10000, capped
    _finite(ident["feature_error"], ident["parameter_error"], ident["test_parameter_error_median"])
    _png(out / "identification.png")
    _checkpoint(out / "checkpoints" / "tldr", "tldr")


def check_identify_env(out: Path, stdout: str, words: list[str]) -> None:
    ident = _json(out / "identification.json")
    assert {"r", "all"} <= set(ident["settings"]) and ident["env_id"] == "tldr_gym/Pendulum-v0"
    _finite(ident["target"]["measured"])
    _png(out / "identification.png")


def check_train(out: Path, stdout: str, words: list[str]) -> None:
    header = _checkpoint(out, "tldr-rb")
    assert header["config"]["steps"] == 20 and header["config"]["lbfgs_steps"] == 20
    assert header["metadata"]["system"] == "acrobot"


def check_tune(out: Path, stdout: str, words: list[str]) -> None:
    best = _json(out / "best.json")
    assert best["trials"]["finished"] + best["trials"]["failed"] == 1
    assert len((out / "trials.csv").read_text().splitlines()) == 2  # header and the one trial
    _png(out / "tuning.png")


def check_train_rl(out: Path, stdout: str, words: list[str]) -> None:
    meta = _json(out / "config.json")
    assert meta["env_id"] == "tldr_gym/Pendulum-v0" and meta["method"] == "sac"
    assert (out / "policy.safetensors").stat().st_size > 1000


def check_evaluate(out: Path, stdout: str, words: list[str]) -> None:
    doc = _json(out / "tracking.json")
    methods = _values(words, "--methods")
    assert all(m in stdout for m in methods)
    assert f"{len(methods) * int(_value(words, '--episodes'))} episodes run" in stdout, stdout
    assert doc  # the records and the summary
    assert methods[-1] in (out / "tracking.md").read_text()
    _png(out / "tracking_error.png")
    _png(out / "rmse_distribution.png")


def check_rollout(out: Path, stdout: str, words: list[str]) -> None:
    video = (out / _value(words, "--video")).read_bytes()
    # a GIF or an MP4 (its ftyp box); 25 H.264 frames compress to about 10 kB
    assert (video[:6] in (b"GIF87a", b"GIF89a") or video[4:8] == b"ftyp") and len(video) > 2000
    _png(out / _value(words, "--plot"))


def check_benchmark(out: Path, stdout: str, words: list[str]) -> None:
    suite = _json(out / "suite.json")
    assert suite["quick"] and suite["episodes"] == 1 and suite["references"] == ["sinusoids"], suite
    assert suite["envs"] == ["tldr_gym/Pendulum-v0"]
    assert (out / "summary.md").read_text().count("|") > 20  # its tables
    _json(out / "summary.json")
    for env in ("Pendulum-v0",):
        for split in ("test", "ood"):
            tracking = _json(out / env / split / "tracking.json")
            assert tracking, (env, split)
            _png(out / env / split / "tracking_error.png")
        for method in ("tldr", "tldr-rb", "maml", "coda"):
            _checkpoint(out / "checkpoints" / env / method, method)


def check_import_rl(out: Path, stdout: str, words: list[str]) -> None:
    meta = _json(out / "config.json")
    assert meta["method"] == "sac" and meta["env_id"] == "tldr_gym/Pendulum-v0"
    assert (out / "policy.safetensors").stat().st_size > 1000


def make_sb3_zip(tmp: Path, words: list[str]) -> None:
    """A stable-baselines3 .zip of one's own, on the observation tldr-gym's RL policies see, where
    the README's ``import-rl`` command reads it."""
    import stable_baselines3 as sb3

    from tldr_gym.policies.rl import RLInterface
    from tldr_gym.training.rl import make_env

    env = make_env(_value(words, "--env"), RLInterface.default(False, 8))
    model = sb3.SAC("MlpPolicy", env, device="cpu", seed=0, policy_kwargs={"net_arch": [32]})
    model.save(tmp / words[2])


CHECKS: dict[str, Callable[[Path, str, list[str]], None]] = {
    "envs": check_envs,
    "pretrained": check_pretrained,
    "paper": check_paper,
    "fewshot": check_fewshot,
    "identify --system": check_identify,
    "identify --env": check_identify_env,
    "train": check_train,
    "tune": check_tune,
    "train-rl": check_train_rl,
    "evaluate": check_evaluate,
    "rollout": check_rollout,
    "benchmark": check_benchmark,
    "import-rl": check_import_rl,
}
PREPARE: dict[str, Callable[[Path, list[str]], None]] = {"import-rl": make_sb3_zip}


def test_the_readme_runs_every_subcommand():
    from tldr_gym.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    keys = [_key(c) for c in COMMANDS]
    assert {k.split()[0] for k in keys} == set(sub.choices)  # type: ignore[attr-defined]
    assert set(keys) == set(CHECKS) == set(TINY)


def test_paper_quick_help_states_its_budget(capsys):
    from tldr_gym.cli import main
    from tldr_gym.paper.experiments import QUICK_PAPER

    with pytest.raises(SystemExit):
        main(["paper", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"{QUICK_PAPER['steps']} training steps, L-BFGS capped at {QUICK_PAPER['steps']}" in text
    assert "shots " + " ".join(map(str, QUICK_PAPER["shots"])) in text


@pytest.mark.parametrize("command", COMMANDS, ids=_key)
def test_readme_command_runs(command, tmp_path):
    key = _key(command)
    words = shlex.split(command) + shlex.split(TINY[key])
    if key in PREPARE:
        PREPARE[key](tmp_path, words)
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run(
        [str(BIN / "tldr-gym"), *words[1:]], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600
    )
    shown = shlex.join(words)
    assert proc.returncode == 0, f"{shown} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    out = tmp_path / _value(words, "--out") if "--out" in words else tmp_path
    CHECKS[key](out, proc.stdout, words)
