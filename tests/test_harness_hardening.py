"""The harness under hostile or careless input: crafted checkpoints, stale results, corrupted
episode files, bad numbers, unreachable schedulers."""

import json
import pickle
import zipfile

import pytest

from tldr_gym.cli import main
from tldr_gym.evaluation import EvaluateConfig, evaluate

ENV = "tldr_gym/Pendulum-v0"

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")


class _WritesMarker:
    """Unpickling this writes a marker file: what a crafted checkpoint would do."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_a_crafted_sb3_zip_is_never_unpickled(tmp_path, capsys):
    marker = tmp_path / "pwned"
    ck = tmp_path / "ck" / "sac"
    ck.mkdir(parents=True)
    with zipfile.ZipFile(ck / "model.zip", "w") as z:
        z.writestr("data", pickle.dumps(_WritesMarker(marker)))
        z.writestr("policy.pth", pickle.dumps(_WritesMarker(marker)))
    assert (
        main(
            [
                "evaluate",
                "--env",
                ENV,
                "--methods",
                "sac",
                "--checkpoints",
                str(tmp_path / "ck"),
                "--out",
                str(tmp_path / "ev"),
                "--episodes",
                "1",
            ]
        )
        == 2
    )
    assert "no checkpoint" in capsys.readouterr().err
    assert not marker.exists()
    assert main(["rollout", "--env", ENV, "--method", "sac", "--checkpoint", str(ck), "--steps", "5"]) == 2
    assert not marker.exists()


@pytest.fixture(scope="module")
def sac_checkpoint(tmp_path_factory):
    root = tmp_path_factory.mktemp("rl")
    assert main(["train-rl", "--env", ENV, "--algo", "sac", "--steps", "64", "--out", str(root / "sac")]) == 0
    return root


def test_rl_checkpoint_checksum_and_env_are_checked(sac_checkpoint, tmp_path, capsys):
    import shutil

    bad = tmp_path / "ck"
    shutil.copytree(sac_checkpoint, bad)
    cfg = json.loads((bad / "sac" / "config.json").read_text())
    cfg["env_id"] = "tldr_gym/Acrobot-v0"
    (bad / "sac" / "config.json").write_text(json.dumps(cfg))
    assert (
        main(["evaluate", "--env", ENV, "--methods", "sac", "--checkpoints", str(bad), "--out", str(tmp_path / "a")])
        == 2
    )
    assert "trained on env 'tldr_gym/Acrobot-v0', asked for 'tldr_gym/Pendulum-v0'" in capsys.readouterr().err
    shutil.rmtree(bad)
    shutil.copytree(sac_checkpoint, bad)
    weights = bad / "sac" / "policy.safetensors"
    data = bytearray(weights.read_bytes())
    data[-3] ^= 0xFF
    weights.write_bytes(bytes(data))
    assert (
        main(["evaluate", "--env", ENV, "--methods", "sac", "--checkpoints", str(bad), "--out", str(tmp_path / "b")])
        == 2
    )
    assert "does not match the checksum" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_a_changed_checkpoint_reruns_its_episodes(sac_checkpoint, tmp_path):
    import shutil

    ck = tmp_path / "ck"
    shutil.copytree(sac_checkpoint, ck)
    cfg = EvaluateConfig(
        ENV, ["oracle", "sac"], str(tmp_path / "ev"), episodes=1, checkpoints=str(ck), n_jobs=1, progress=False
    )
    assert evaluate(cfg)["ran"] == 2
    assert evaluate(cfg)["ran"] == 0
    argv = ["train-rl", "--env", ENV, "--algo", "sac", "--steps", "64", "--seed", "1", "--out", str(ck / "sac")]
    assert main(argv) == 2  # a policy of another seed is there: refused
    assert main([*argv, "--overwrite"]) == 0  # new weights in the same folder, on purpose
    with pytest.raises(
        ValueError, match=r"checkpoint_sha256.sac = '[0-9a-f]{15}\.\.\.' there, '[0-9a-f]{15}\.\.\.' here"
    ):
        evaluate(cfg)  # the folder's sac episodes are another model's
    again = evaluate(cfg, checkpoints_may_change=True)  # the benchmark's way: the changed model's episodes rerun
    assert again["ran"] == 1 and again["skipped"] == 1
    shutil.rmtree(ck / "sac")
    with pytest.raises(ValueError, match="sac does not exist"):
        evaluate(cfg)


@pytest.mark.parametrize("content", [b"[]", b"null", b"\xff\xfe\x00garbage", b'{"method": "oracle"}', "dir"])
def test_a_corrupted_episode_file_is_set_aside_and_rerun(tmp_path, content):
    cfg = EvaluateConfig(ENV, ["oracle"], str(tmp_path / "ev"), episodes=2, n_jobs=1, progress=False)
    first = evaluate(cfg)
    path = sorted((tmp_path / "ev" / "episodes").glob("*.json"))[0]
    path.unlink()
    if content == "dir":
        path.mkdir()
    else:
        path.write_bytes(content)
    with pytest.warns(RuntimeWarning, match=path.name):
        second = evaluate(cfg)
    assert second["ran"] == 1 and second["summary"] == first["summary"]
    assert list(path.parent.glob(path.name + ".corrupt*"))


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--seed", "-1"], "seed = -1 is invalid"),
        (["--jobs", "0"], "jobs = 0 is invalid"),
        (["--episodes", "0"], "episodes = 0 is invalid"),
        (["--shots", "0"], "shots = 0 is invalid"),
        (["--forgetting", "1.5"], "forgetting = 1.5 is invalid"),
        (["--backend", "dask", "--scheduler", "tcp://127.0.0.1:9"], "no Dask scheduler answers"),
    ],
)
def test_bad_numbers_fail_before_any_work(tmp_path, argv, message, capsys):
    out = tmp_path / "never"
    assert main(["evaluate", "--env", ENV, "--methods", "oracle", "--out", str(out), *argv]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_out_under_a_file_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    assert main(["evaluate", "--env", ENV, "--methods", "oracle", "--out", str(tmp_path / "file" / "ev")]) == 2
    assert "is a file, not a directory" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--steps", "0"], "--steps = 0 is invalid"),
        (["--shots", "0"], "--shots = 0 is invalid"),
        (["--seed", "-1"], "--seed = -1 is invalid"),
        (["--method", "tldr"], "needs --checkpoint"),
    ],
)
def test_rollout_checks_its_numbers(argv, message, capsys):
    assert main(["rollout", "--env", ENV, *argv]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["identify", "--system", "dipole", "--shots", "0"], "--shots = 0 is invalid"),
        (["identify", "--system", "acrobot", "--known-tasks", "2"], "needs at least r = 3 known tasks"),
        (["fewshot", "--system", "dipole", "--shots", "0"], "shots [0] are invalid"),
        (["fewshot", "--system", "dipole", "--draws", "0"], "--draws = 0 is invalid"),
        (["train", "--system", "dipole", "--method", "tldr", "--seed", "-1"], "--seed = -1 is invalid"),
        (["train", "--system", "dipole", "--method", "tldr", "--set", "hidden=16"], "hidden"),
        (["train", "--env", ENV, "--system", "dipole", "--method", "tldr"], "exactly one of --env"),
        (["train", "--env", ENV, "--method", "tldr", "--set", "steps=3"], "--set applies to --system"),
    ],
)
def test_meta_commands_refuse_before_leaving_anything_behind(tmp_path, argv, message, capsys):
    out = tmp_path / "never"
    assert main([*argv, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def _children(pid):
    import subprocess

    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def test_workers_end_with_an_interrupted_evaluate(tmp_path):
    """SIGTERM to `tldr-gym evaluate` ends its joblib workers too (they used to idle on, 370 MB each)."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    cmd = [
        str(Path(sys.executable).parent / "tldr-gym"),
        "evaluate",
        "--env",
        ENV,
        "--methods",
        "oracle",
        "regressor",
        "--episodes",
        "40",
        "--jobs",
        "2",
        "--no-progress",
        "--out",
        str(tmp_path / "ev"),
    ]
    proc = subprocess.Popen(cmd, env={**os.environ, "MUJOCO_GL": "egl"})
    try:
        deadline = time.time() + 60
        while time.time() < deadline and not list((tmp_path / "ev" / "episodes").glob("*.json")):
            time.sleep(0.2)
        workers = [w for c in _children(proc.pid) for w in [c, *_children(c)]]
        assert workers, "evaluate started no worker processes"
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        time.sleep(3)
        alive = [
            w
            for w in workers
            if os.path.exists(f"/proc/{w}") and "zombie" not in open(f"/proc/{w}/status").read().lower()
        ]
        assert not alive, f"worker processes {alive} outlived evaluate"
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--jobs", "0"], "n_jobs = 0 is invalid"),
        (["--episodes", "0"], "episodes = 0 is invalid"),
        (["--rl-steps", "0"], "rl_steps = 0 is invalid"),
    ],
)
def test_benchmark_checks_its_numbers_before_any_work(tmp_path, argv, message, capsys):
    out = tmp_path / "never"
    assert main(["benchmark", "--out", str(out), *argv]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_a_checkpoint_of_another_env_is_refused_before_any_episode(tmp_path, capsys):
    from tldr_gym import pretrained

    out = tmp_path / "never"
    assert (
        main(
            [
                "evaluate",
                "--env",
                "tldr_gym/Acrobot-v0",
                "--methods",
                "oracle",
                "pd",
                "tldr",
                "--checkpoints",
                str(pretrained.ROOT / "TwoLinkArm-v0"),
                "--out",
                str(out),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "tldr_gym/TwoLinkArm-v0" in err and "tldr_gym/Acrobot-v0" in err
    assert not out.exists()
