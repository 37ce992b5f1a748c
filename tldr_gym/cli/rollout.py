"""``tldr-gym rollout``: one episode of an env under a policy, recorded as a video or GIF."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_commands(sub: argparse._SubParsersAction) -> None:
    from tldr_gym.defaults import DEFAULTS
    from tldr_gym.envs import env_ids
    from tldr_gym.evaluation.methods import method_names

    p = sub.add_parser("rollout", help="run one episode and record it as a video (.mp4) or GIF (.gif)")
    p.add_argument("--env", required=True, help=f"a registered id: {', '.join(env_ids())}")
    p.add_argument("--method", default="pd", help=f"the policy: one of {', '.join(method_names())} (default pd)")
    p.add_argument(
        "--checkpoint",
        type=Path,
        default=None,
        help="the method's checkpoint directory (learned and RL methods), or 'pretrained': the "
        "model shipped with tldr-gym",
    )
    p.add_argument("--shots", type=int, default=None, help="adaptation shots K (default K = r, r the true rank)")
    p.add_argument(
        "--bandwidth",
        type=float,
        default=DEFAULTS.bandwidth,
        help=f"error-dynamics bandwidth, rad/s (default {DEFAULTS.bandwidth:g})",
    )
    p.add_argument("--split", default="test", help="parameter split: train, test or ood (default test)")
    p.add_argument("--seed", type=int, default=0, help="seed of the episode (default 0)")
    p.add_argument("--steps", type=int, default=None, help="steps to run (default: the full episode)")
    p.add_argument("--video", type=Path, default=None, help="output .mp4 or .gif")
    p.add_argument("--frame-skip", type=int, default=4, help="record every n-th step (default 4: 25 fps)")
    p.add_argument("--size", type=int, default=320, help="frame width and height in pixels")
    p.add_argument("--plot", type=Path, default=None, help="a PNG of reference against state")
    p.set_defaults(func=rollout_command)


def _check_int(name: str, value: int | None, low: int, high: int | None = None) -> None:
    if value is not None and not (value >= low and (high is None or value <= high)):
        rng = f"[{low}, {high}]" if high is not None else f">= {low}"
        raise ValueError(f"{name} = {value} is invalid; valid range is integers {rng}")


def rollout_command(args: argparse.Namespace) -> int:
    import gymnasium as gym
    import numpy as np

    from tldr_gym.envs import env_spec
    from tldr_gym.evaluation.harness import check_output_dir
    from tldr_gym.evaluation.loop import rollout
    from tldr_gym.evaluation.methods import check_checkpoint, get_method, make_policy
    from tldr_gym.physics.parameters import check_split

    spec = env_spec(args.env)
    check_split(args.split)
    method = get_method(args.method)
    _check_int("--steps", args.steps, 1)
    _check_int("--shots", args.shots, 1, 999)
    _check_int("--seed", args.seed, 0, 2**31 - 1)
    _check_int("--frame-skip", args.frame_skip, 1)
    _check_int("--size", args.size, 16, 4096)
    if not (args.bandwidth > 0 and np.isfinite(args.bandwidth)):
        raise ValueError(f"--bandwidth = {args.bandwidth} is invalid; valid range is (0, inf) rad/s")
    if method.needs == "checkpoint" and args.checkpoint is None:
        raise ValueError(f"method {args.method!r} needs --checkpoint DIR (or --checkpoint pretrained)")
    check_checkpoint(args.method, args.env, checkpoint=args.checkpoint)
    for path, suffixes in ((args.video, (".mp4", ".gif")), (args.plot, (".png",))):
        if path is not None:
            if path.suffix.lower() not in suffixes:
                raise ValueError(f"{path} must end in {' or '.join(suffixes)}")
            check_output_dir(path.parent)

    record = args.video is not None
    env = gym.make(
        args.env, split=args.split, render_mode="rgb_array" if record else None, width=args.size, height=args.size
    )
    policy = make_policy(
        args.method, env, args.shots, bandwidth=args.bandwidth, checkpoint=args.checkpoint, seed=args.seed
    )
    ep = rollout(
        env,
        policy,
        seed=args.seed,
        max_steps=args.steps,
        record=("tracking_error", "reference", "time"),
        render_every=args.frame_skip if record else 0,
        record_states=True,
    )
    env.close()
    rmse = float(np.sqrt(np.mean(ep["tracking_error"] ** 2)))
    print(
        f"{args.env} {args.method} split={args.split} seed={args.seed}: {ep.steps} steps, "
        f"tracking RMSE {rmse:.4f} rad, return {ep.rewards.sum():.2f}"
    )
    if record:
        write_video(args.video, ep.frames, fps=max(1, round(100 / args.frame_skip)))
        print(f"wrote {args.video}")
    if args.plot is not None:
        assert ep.states is not None
        tracked = list(spec.tracked_joints)
        plot_tracking(
            args.plot,
            ep["time"],
            ep["reference"][:, 0, :],
            ep.states[:, tracked],
            [spec.joint_names[j] for j in tracked],
            title=f"{args.env} ({args.method})",
        )
        print(f"wrote {args.plot}")
    return 0


def write_video(path: Path, frames, fps: int) -> None:
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        imageio.mimsave(path, frames, duration=1000 / fps, loop=0)
    else:
        imageio.mimsave(path, frames, fps=fps, macro_block_size=1)


def plot_tracking(path: Path, time, reference, state, joint_names, title: str) -> None:
    """Reference and joint angle over time, one panel per tracked joint (named as a person would)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = state.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(7, 2.4 * n), sharex=True, squeeze=False)
    for j, ax in enumerate(axes[:, 0]):
        ax.plot(time, reference[:, j], "k--", label="reference")
        ax.plot(time, state[:, j], label="joint angle")
        ax.set_ylabel(f"{joint_names[j]} angle (rad)")
    axes[0, 0].set_title(title)
    axes[0, 0].legend(loc="upper right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
