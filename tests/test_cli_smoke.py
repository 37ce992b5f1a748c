"""The smoke tier: every ``tldr-gym`` subcommand run end to end, as a user runs it (the console
script of this venv, a fresh process, in a temporary directory), on a tiny budget, each output
file checked to exist and to hold what it should. A default path that fails cannot land again
(issue 20: ``tldr-gym paper`` and ``fewshot`` failed at once for every system on main).

``SMOKE_COMMANDS`` are the README's "Command line" commands with tiny budgets, written out as
a user types them (relative output paths, run in ``tmp_path``), so they compare line by line
with the README. Select the tier with ``pytest -m smoke``.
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

#: one command per subcommand (identify twice: a closed-form system and an env's shipped model)
SMOKE_COMMANDS = [
    "tldr-gym envs",
    "tldr-gym paper --quick --out paper --no-progress",
    "tldr-gym fewshot --system dipole --shots 1 2 --steps 20 --draws 1 --out fewshot --no-progress",
    "tldr-gym identify --system acrobot --steps 30 --every 10 --out identify --no-progress",
    "tldr-gym identify --env tldr_gym/Pendulum-v0 --known-tasks r all --draws 2 --test-tasks 4 --out identify-env "
    "--no-progress",
    "tldr-gym train --system acrobot --method tldr-rb --steps 20 --out train --no-progress",
    "tldr-gym tune --env tldr_gym/Pendulum-v0 --method tldr --trials 1 --quick --no-preset --out tune --no-progress",
    "tldr-gym train-rl --env tldr_gym/Pendulum-v0 --algo sac --steps 64 --eval-every none --out train-rl --no-progress",
    "tldr-gym evaluate --env tldr_gym/Pendulum-v0 --methods pd tldr ppo --episodes 2 --split test "
    "--checkpoints pretrained --out evaluate --no-progress",
    "tldr-gym rollout --env tldr_gym/TwoLinkArm-v0 --method tldr --checkpoint pretrained --steps 100 "
    "--video rollout.gif --plot rollout.png",
    "tldr-gym benchmark --quick --episodes 1 --envs tldr_gym/Pendulum-v0 --references sinusoids --sensing ideal "
    "--scenarios --out benchmark",
    "tldr-gym import-rl sb3.zip --env tldr_gym/Pendulum-v0 --method sac --trust-pickle --out import-rl",
]

BIN = Path(sys.executable).parent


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


def check_envs(tmp: Path, stdout: str) -> None:
    from tldr_gym.envs import ENV_IDS

    assert all(env_id in stdout for env_id in ENV_IDS) and "ood" in stdout


def check_paper(tmp: Path, stdout: str) -> None:
    from tldr_gym.meta.experiments import QUICK_PAPER

    summary = _json(tmp / "paper" / "summary.json")
    assert set(summary) == {"dipole", "acrobot"}
    assert "not results" in (tmp / "paper" / "summary.md").read_text()
    for system, methods in (("dipole", ["tldr", "maml", "anil", "coda"]), ("acrobot", ["tldr", "tldr-rb"])):
        row = summary[system]
        assert row["quick"] and row["steps"] == QUICK_PAPER["steps"]
        assert set(methods) <= set(row["median_at_r_shots"])  # the default methods: those that apply
        _finite(*row["median_at_r_shots"].values(), row["feature_error"], row["parameter_error"])
        few = _json(tmp / "paper" / system / "fewshot.json")
        assert {r["shots"] for r in few["results"]} == set(QUICK_PAPER["shots"])
        assert all(cfg["steps"] == QUICK_PAPER["steps"] for cfg in few["learner_configs"].values())
        assert all(cfg.get("lbfgs_steps", 0) <= QUICK_PAPER["steps"] for cfg in few["learner_configs"].values())
        _png(tmp / "paper" / system / "fewshot.png")  # Figure 2
        _png(tmp / "paper" / system / "identification.png")  # Figure 3
    _png(tmp / "paper" / "dipole" / "figure1.png")  # Figure 1
    assert "tldr-rb" not in _json(tmp / "paper" / "dipole" / "fewshot.json")["learner_configs"]
    assert "tldr-rb" in _json(tmp / "paper" / "acrobot" / "fewshot.json")["learner_configs"]


def check_fewshot(tmp: Path, stdout: str) -> None:
    few = _json(tmp / "fewshot" / "fewshot.json")
    assert few["fewshot_config"]["methods"] == ["tldr", "maml", "anil", "coda"]
    assert few["learner_configs"]["tldr"]["lbfgs_steps"] == 20  # --steps caps L-BFGS (3000 in the preset)
    rows = few["results"]
    assert {(r["method"], r["shots"]) for r in rows} == {
        (m, s) for m in ("tldr", "maml", "anil", "coda") for s in (1, 2)
    }
    assert all(r["min"] <= r["median"] <= r["max"] for r in rows)
    assert (tmp / "fewshot" / "fewshot.csv").read_text().startswith("method,shots,min,median,max")
    _png(tmp / "fewshot" / "fewshot.png")
    _png(tmp / "fewshot" / "figure1.png")


def check_identify(tmp: Path, stdout: str) -> None:
    ident = _json(tmp / "identify" / "identification.json")
    assert [c["step"] for c in ident["curve"]][:3] == [10, 20, 30]
    assert ident["learner_config"]["lbfgs_steps"] == 30  # the identification preset's 10000, capped
    _finite(ident["feature_error"], ident["parameter_error"], ident["test_parameter_error_median"])
    _png(tmp / "identify" / "identification.png")
    _checkpoint(tmp / "identify" / "checkpoints" / "tldr", "tldr")


def check_identify_env(tmp: Path, stdout: str) -> None:
    ident = _json(tmp / "identify-env" / "identification.json")
    assert {"r", "all"} <= set(ident["settings"]) and ident["env_id"] == "tldr_gym/Pendulum-v0"
    _finite(ident["target"]["measured"])
    _png(tmp / "identify-env" / "identification.png")


def check_train(tmp: Path, stdout: str) -> None:
    header = _checkpoint(tmp / "train", "tldr-rb")
    assert header["config"]["steps"] == 20 and header["config"]["lbfgs_steps"] == 20
    assert header["metadata"]["system"] == "acrobot"


def check_tune(tmp: Path, stdout: str) -> None:
    best = _json(tmp / "tune" / "best.json")
    assert best["trials"]["finished"] + best["trials"]["failed"] == 1
    assert len((tmp / "tune" / "trials.csv").read_text().splitlines()) == 2  # header and the one trial
    _png(tmp / "tune" / "tuning.png")


def check_train_rl(tmp: Path, stdout: str) -> None:
    meta = _json(tmp / "train-rl" / "config.json")
    assert meta["env_id"] == "tldr_gym/Pendulum-v0" and meta["method"] == "sac"
    assert (tmp / "train-rl" / "policy.safetensors").stat().st_size > 1000


def check_evaluate(tmp: Path, stdout: str) -> None:
    doc = _json(tmp / "evaluate" / "tracking.json")
    assert "pd" in stdout and "tldr" in stdout and "4 episodes run" not in stdout  # 3 methods x 2 episodes
    assert "6 episodes run" in stdout, stdout
    assert doc  # the records and the summary
    assert "tldr" in (tmp / "evaluate" / "tracking.md").read_text()
    _png(tmp / "evaluate" / "tracking_error.png")
    _png(tmp / "evaluate" / "rmse_distribution.png")


def check_rollout(tmp: Path, stdout: str) -> None:
    gif = (tmp / "rollout.gif").read_bytes()
    assert gif[:6] in (b"GIF87a", b"GIF89a") and len(gif) > 10_000
    _png(tmp / "rollout.png")


def check_benchmark(tmp: Path, stdout: str) -> None:
    suite = _json(tmp / "benchmark" / "suite.json")
    assert suite["quick"] and suite["episodes"] == 1 and suite["references"] == ["sinusoids"], suite
    assert suite["envs"] == ["tldr_gym/Pendulum-v0"]
    assert (tmp / "benchmark" / "summary.md").read_text().count("|") > 20  # its tables
    _json(tmp / "benchmark" / "summary.json")
    for env in ("Pendulum-v0",):
        for split in ("test", "ood"):
            tracking = _json(tmp / "benchmark" / env / split / "tracking.json")
            assert tracking, (env, split)
            _png(tmp / "benchmark" / env / split / "tracking_error.png")
        for method in ("tldr", "tldr-rb", "maml", "coda"):
            _checkpoint(tmp / "benchmark" / "checkpoints" / env / method, method)


def check_import_rl(tmp: Path, stdout: str) -> None:
    meta = _json(tmp / "import-rl" / "config.json")
    assert meta["method"] == "sac" and meta["env_id"] == "tldr_gym/Pendulum-v0"
    assert (tmp / "import-rl" / "policy.safetensors").stat().st_size > 1000


def make_sb3_zip(tmp: Path) -> None:
    """A stable-baselines3 .zip of one's own, on the observation tldr-gym's RL policies see."""
    import stable_baselines3 as sb3

    from tldr_gym.evaluation.rl import make_env
    from tldr_gym.evaluation.rl_obs import RLInterface

    env = make_env("tldr_gym/Pendulum-v0", RLInterface.default(False, 8))
    sb3.SAC("MlpPolicy", env, device="cpu", seed=0, policy_kwargs={"net_arch": [32]}).save(tmp / "sb3.zip")


CHECKS: dict[str, Callable[[Path, str], None]] = {
    "envs": check_envs,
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
PREPARE: dict[str, Callable[[Path], None]] = {"import-rl": make_sb3_zip}


def _key(command: str) -> str:
    words = shlex.split(command)
    return f"{words[1]} {words[2]}" if words[1] == "identify" else words[1]


def test_every_subcommand_has_a_smoke_command():
    from tldr_gym.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert {_key(c).split()[0] for c in SMOKE_COMMANDS} == set(sub.choices)  # type: ignore[attr-defined]
    assert [_key(c) for c in SMOKE_COMMANDS] == list(CHECKS)


def test_paper_quick_help_states_its_budget(capsys):
    from tldr_gym.cli import main
    from tldr_gym.meta.experiments import QUICK_PAPER

    with pytest.raises(SystemExit):
        main(["paper", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"{QUICK_PAPER['steps']} training steps, L-BFGS capped at {QUICK_PAPER['steps']}" in text
    assert "shots " + " ".join(map(str, QUICK_PAPER["shots"])) in text


@pytest.mark.parametrize("command", SMOKE_COMMANDS, ids=_key)
def test_smoke(command, tmp_path):
    words = shlex.split(command)
    assert words[0] == "tldr-gym"
    key = _key(command)
    if key in PREPARE:
        PREPARE[key](tmp_path)
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run(
        [str(BIN / "tldr-gym"), *words[1:]], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, f"{command} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    CHECKS[key](tmp_path, proc.stdout)
