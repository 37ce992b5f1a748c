"""A newcomer's first commands: rollout takes evaluate's options and runs evaluate's episode, the
shipped models are listed, and the errors met first say what to do."""

import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from tldr_gym import pretrained
from tldr_gym.cli import build_parser, main
from tldr_gym.cli.rollout import tracking_figure
from tldr_gym.evaluation import EvaluateConfig, evaluate

ROOT = Path(__file__).parents[1]
PENDULUM = "tldr_gym/Pendulum-v0"


def _rmse(out: str) -> float:
    return float(re.search(r"tracking RMSE ([0-9.]+) rad", out).group(1))


def test_rollout_runs_the_episode_evaluate_runs_realistic_sensing_payload_and_all(tmp_path, capsys):
    options = {"sensing": "realistic", "reference": "min_jerk", "scenario": "payload"}
    doc = evaluate(
        EvaluateConfig(
            PENDULUM, ["regressor"], str(tmp_path / "ev"), episodes=1, seed=5, n_jobs=1, progress=False, **options
        )
    )
    capsys.readouterr()
    argv = ["rollout", "--env", PENDULUM, "--method", "regressor", "--seed", "5", "--no-progress"]
    for name, value in options.items():
        argv += [f"--{name}", value]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "sensing=realistic" in out and "scenario=payload" in out and "reference=min_jerk" in out
    # the same episode (policy, measured path, payload event): equal up to the 4 decimals printed
    assert abs(_rmse(out) - doc["results"][0]["rmse"]) <= 5e-5
    assert main([*argv[:-6], "--no-progress"]) == 0  # ideal sensing on sinusoids: another episode
    assert abs(_rmse(capsys.readouterr().out) - doc["results"][0]["rmse"]) > 1e-4


def test_rollout_takes_the_checkpoints_folder_and_still_the_deprecated_checkpoint(capsys):
    base = ["rollout", "--env", PENDULUM, "--method", "tldr", "--steps", "30", "--no-progress"]
    assert main([*base, "--checkpoints", "pretrained"]) == 0
    first = capsys.readouterr()
    assert main([*base, "--checkpoints", str(pretrained.ROOT / "Pendulum-v0")]) == 0
    assert _rmse(capsys.readouterr().out) == _rmse(first.out)
    assert main([*base, "--checkpoint", str(pretrained.path(PENDULUM, "tldr"))]) == 0
    deprecated = capsys.readouterr()
    assert "--checkpoint is deprecated" in deprecated.err and _rmse(deprecated.out) == _rmse(first.out)


def test_rollout_videos_default_to_480_px():
    args = build_parser().parse_args(["rollout", "--env", PENDULUM])
    assert args.size == 480 and args.no_progress is False


@pytest.mark.parametrize("env_id", [PENDULUM, "tldr_gym/Acrobot-v0", "tldr_gym/TwoLinkArm-v0"])
def test_frames_are_framed_on_the_robot_with_a_visible_target(env_id):
    env = gym.make(env_id, render_mode="rgb_array", width=480, height=480, start_noise=0.0)
    env.reset(seed=0)
    frame = env.render().astype(int)
    env.close()
    red = (frame[..., 0] > 150) & (frame[..., 1] < 90) & (frame[..., 2] < 90)
    robot = (frame.max(-1) - frame.min(-1) > 80) & ~red
    rows = np.nonzero(robot)[0]
    # hanging at rest the chain spans at least 38 % of the frame's height (it spanned 31-36 % before)
    assert (rows.max() - rows.min()) / 480 >= 0.38
    # the target sits on the tip (the episode starts on the reference) and still shows around it
    assert red.sum() >= 200


def test_the_plot_adds_the_tracking_error_on_a_log_scale_and_the_rmse_in_the_title():
    import matplotlib.pyplot as plt

    t = np.linspace(0, 1, 101)
    error = np.full((101, 1), 0.01)
    fig = tracking_figure(t, np.sin(t)[:, None], np.sin(t)[:, None] + 0.01, ["shoulder"], "pend", error=error)
    assert len(fig.axes) == 2 and fig.axes[1].get_yscale() == "log"
    assert fig.axes[0].get_title() == "pend: tracking RMSE 1.00e-02 rad"
    plt.close(fig)


def test_pretrained_lists_every_shipped_model_with_its_documented_error(capsys):
    assert main(["pretrained"]) == 0
    out = capsys.readouterr().out
    shipped = pretrained.available()
    assert set(pretrained.index()) == set(shipped)  # the same (env id, method) keys
    for env_id, method in shipped:
        assert re.search(rf"{re.escape(env_id)} +{re.escape(method)} +median RMSE", out), (env_id, method)
    assert f"{len(shipped)} models" in out
    assert main(["pretrained", "--env", "Acrobot-v0"]) == 0
    assert "Pendulum-v0" not in capsys.readouterr().out.split("\n\n")[0]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["rollout", "--env", PENDULUM, "--reference"], "usage: tldr-gym rollout"),
        (["rollout", "--env", PENDULUM, "--bogus"], "usage: tldr-gym rollout"),
        (["evaluate", "--env", PENDULUM, "--methods", "pd", "--out", "x", "--bogus"], "usage: tldr-gym evaluate"),
    ],
)
def test_a_subcommands_argument_errors_show_its_own_usage(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "usage: tldr-gym [-h] COMMAND" not in err


def test_the_errors_a_newcomer_meets_say_what_is_wrong(tmp_path, capsys):
    missing = tmp_path / "nowhere"
    cases = [
        (["rollout", "--env", PENDULUM, "--method", "tldr", "--checkpoints", str(missing)], "does not exist"),
        (["rollout", "--env", PENDULUM, "--method", "tldr", "--checkpoint", str(missing / "tldr")], "does not exist"),
        (
            ["tune", "--env", PENDULUM, "--method", "tldr-rb", "--trials", "1", "--out", str(tmp_path / "t")],
            "'tldr-rb' is not tunable",
        ),
        (
            ["import-rl", str(missing / "policy.zip"), "--env", PENDULUM, "--out", str(tmp_path / "rl")],
            "policy.zip does not exist",
        ),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert message in err and f"tldr-gym {argv[0]}: error:" in err, err
    assert not (tmp_path / "t").exists() and not (tmp_path / "rl").exists()


def test_benchmark_tables_before_a_benchmark_says_what_to_run(tmp_path):
    done = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "benchmark_tables.py"), str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode != 0 and "Traceback" not in done.stderr
    assert "run the benchmark first" in done.stderr and "tldr-gym benchmark" in done.stderr
