"""The command line: help, the env listing, recorded rollouts and clear errors on bad input."""

import json
import subprocess
import sys
from pathlib import Path

import imageio.v2 as imageio
import imageio_ffmpeg
import pytest
from conftest import ALL_ENV_IDS

from tldr_gym.cli import main

ROOT = Path(__file__).parents[1]


def test_help_lists_the_commands(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for command in ("envs", "rollout"):
        assert command in out


def test_envs_lists_ids_parameters_and_ranges_per_split(capsys):
    assert main(["envs"]) == 0
    out = capsys.readouterr().out
    for env_id in (*ALL_ENV_IDS, "tldr_gym/PendulumSwingup-v0", "tldr_gym/AcrobotSwingup-v0"):
        assert env_id in out
    assert "swing-up and balance" in out and "mass2" in out and "[0.8, 1.2]" in out and "[0.5, 0.8) U (1.2, 1.6]" in out


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_rollout_records_a_video_and_plot(tmp_path, suffix, capsys):
    video, plot = tmp_path / f"episode{suffix}", tmp_path / "tracking.png"
    code = main(
        [
            "rollout",
            "--env",
            "tldr_gym/Acrobot-v0",
            "--method",
            "pd",
            "--steps",
            "40",
            "--size",
            "64",
            "--video",
            str(video),
            "--plot",
            str(plot),
        ]
    )
    assert code == 0
    if suffix == ".gif":
        frames = imageio.mimread(video)
        assert len(frames) == 10 and frames[0].shape[:2] == (64, 64)
    else:
        n_frames, _ = imageio_ffmpeg.count_frames_and_secs(str(video))
        assert n_frames == 10
    assert plot.stat().st_size > 1000
    assert "tracking RMSE" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["rollout", "--env", "tldr_gym/Nope-v0"], "valid envs are tldr_gym/Pendulum-v0"),
        (["rollout", "--env", "tldr_gym/Pendulum-v0", "--method", "magic"], "valid methods are"),
        (["rollout", "--env", "tldr_gym/Pendulum-v0", "--split", "dev"], "valid splits are train, test, ood"),
        (["rollout", "--env", "tldr_gym/Pendulum-v0", "--video", "out.avi"], "must end in .mp4 or .gif"),
    ],
)
def test_bad_arguments_fail_before_any_work(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_console_script_and_env_benchmark_run(tmp_path):
    bindir = Path(sys.executable).parent
    out = subprocess.run([str(bindir / "tldr-gym"), "--help"], capture_output=True, text=True, check=True)
    assert "rollout" in out.stdout
    subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "env_speed.py"),
            "--steps",
            "50",
            "--rounds",
            "1",
            "--out",
            str(tmp_path),
        ],
        check=True,
        capture_output=True,
    )
    result = json.loads((tmp_path / "env_speed.json").read_text())
    assert {row["env"] for row in result["results"]} >= set(ALL_ENV_IDS) | {"Acrobot-v1"}


def test_train_rl_patience_and_evaluations_can_be_switched_off(capsys):
    from tldr_gym.cli import build_parser

    base = ["train-rl", "--env", "tldr_gym/Pendulum-v0", "--steps", "10", "--out", "unused"]
    args = build_parser().parse_args([*base, "--patience", "none", "--eval-every", "None"])
    assert args.patience is None and args.eval_every is None
    args = build_parser().parse_args([*base, "--patience", "3"])
    assert args.patience == 3 and args.eval_every is None  # the RLConfig defaults otherwise
    with pytest.raises(SystemExit) as exit_info:
        build_parser().parse_args([*base, "--patience", "maybe"])
    assert exit_info.value.code == 2
    assert "expected an integer or 'none', got 'maybe'" in capsys.readouterr().err
