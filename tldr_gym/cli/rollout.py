"""``tldr-gym rollout``: one episode of an env under a policy, recorded as a video or GIF."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def add_commands(sub: argparse._SubParsersAction) -> None:
    from tldr_gym.cli.options import add_episode_fields, add_field
    from tldr_gym.envs import env_ids
    from tldr_gym.evaluation.harness import EvaluateConfig
    from tldr_gym.policies.methods import method_names

    E = EvaluateConfig  # the options evaluate has, with its defaults and help
    p = sub.add_parser("rollout", help="run one episode and record it as a video (.mp4) or GIF (.gif)")
    p.add_argument("--env", required=True, help=f"a registered id: {', '.join(env_ids())}")
    p.add_argument("--method", default="pd", help=f"the policy: one of {', '.join(method_names())} (default pd)")
    add_field(
        p,
        E,
        "checkpoints",
        help="directory holding <method>/ checkpoints (learned and RL methods), as evaluate takes, or "
        "'pretrained': the models shipped with tldr-gym",
    )
    p.add_argument(
        "--checkpoint",
        type=Path,
        default=None,
        help="deprecated: the method's own checkpoint directory (use --checkpoints, the folder above it)",
    )
    add_field(p, E, "shots", type=int, help="adaptation shots K (default K = r, r the env's true rank)")
    add_field(p, E, "split", help="parameter split: train, test or ood (default test)")
    add_episode_fields(p, E)
    p.add_argument("--seed", type=int, default=0, help="seed of the episode (default 0)")
    p.add_argument("--steps", type=int, default=None, help="steps to run (default: the full episode)")
    p.add_argument("--video", type=Path, default=None, help="output .mp4 or .gif")
    p.add_argument("--frame-skip", type=int, default=4, help="record every n-th step (default 4: 25 fps)")
    p.add_argument("--size", type=int, default=480, help="frame width and height in pixels (default 480)")
    p.add_argument("--plot", type=Path, default=None, help="a PNG of reference against state, and the tracking error")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=rollout_command)


def _check_int(name: str, value: int | None, low: int, high: int | None = None) -> None:
    if value is not None and not (value >= low and (high is None or value <= high)):
        rng = f"[{low}, {high}]" if high is not None else f">= {low}"
        raise ValueError(f"{name} = {value} is invalid; valid range is integers {rng}")


class _Ticking:
    """A policy that advances a progress bar by one step per action."""

    def __init__(self, policy: Any, bar: Any):
        self.policy, self.bar = policy, bar

    def reset(self, info: Any) -> None:
        self.policy.reset(info)

    def act(self, obs: Any) -> Any:
        self.bar.update(1)
        return self.policy.act(obs)

    def observe(self, info: Any) -> None:
        self.policy.observe(info)

    def diagnostics(self) -> dict[str, Any]:
        return self.policy.diagnostics()


def rollout_command(args: argparse.Namespace) -> int:
    import sys

    import gymnasium as gym
    import numpy as np
    from tqdm.auto import tqdm

    from tldr_gym.cli.options import field_default
    from tldr_gym.defaults import default_shots
    from tldr_gym.envs import env_spec
    from tldr_gym.envs.reference import reference_family
    from tldr_gym.evaluation.episode import (
        EpisodeJob,
        _measured,
        check_scenario,
        check_sensing,
        payload_event,
    )
    from tldr_gym.evaluation.harness import EvaluateConfig, check_output_dir
    from tldr_gym.evaluation.loop import rollout
    from tldr_gym.physics.parameters import check_split
    from tldr_gym.policies.methods import check_checkpoint, get_method, make_policy

    spec = env_spec(args.env)
    check_split(args.split)
    method = get_method(args.method)
    check_scenario(args.scenario)
    check_sensing(args.sensing)
    reference_family(args.reference, spec.default_reference)
    _check_int("--steps", args.steps, 1)
    _check_int("--shots", args.shots, 1, 999)
    _check_int("--seed", args.seed, 0, 2**31 - 1)
    _check_int("--frame-skip", args.frame_skip, 1)
    _check_int("--size", args.size, 16, 4096)
    if args.bandwidth is not None and not (args.bandwidth > 0 and np.isfinite(args.bandwidth)):
        raise ValueError(f"--bandwidth = {args.bandwidth} is invalid; valid range is (0, inf) rad/s")
    if not (0 < args.forgetting <= 1):
        raise ValueError(f"--forgetting = {args.forgetting} is invalid; valid range is (0, 1]")
    if args.checkpoint is not None:
        if args.checkpoints is not None:
            raise ValueError(
                "give one of --checkpoints DIR (the folder above <method>/) and the deprecated --checkpoint"
            )
        print(
            "tldr-gym rollout: --checkpoint is deprecated and goes in the next release; use --checkpoints "
            f"{args.checkpoint.parent if str(args.checkpoint) != 'pretrained' else 'pretrained'} "
            "(the folder above the method's, as evaluate takes)",
            file=sys.stderr,
        )
    if method.needs == "checkpoint" and args.checkpoint is None and args.checkpoints is None:
        raise ValueError(
            f"method {args.method!r} needs --checkpoints DIR holding {args.method}/ (or --checkpoints pretrained)"
        )
    path = check_checkpoint(args.method, args.env, checkpoints=args.checkpoints, checkpoint=args.checkpoint)
    for out, suffixes in ((args.video, (".mp4", ".gif")), (args.plot, (".png",))):
        if out is not None:
            if out.suffix.lower() not in suffixes:
                raise ValueError(f"{out} must end in {' or '.join(suffixes)}")
            check_output_dir(out.parent)

    # the episode evaluate would run (its env, policy and realistic-sensing path), one of them
    shots = args.shots if args.shots is not None else default_shots(spec.rank)
    job = EpisodeJob(
        args.env,
        args.split,
        args.method,
        episode=0,
        seed=args.seed,
        shots=shots,
        scenario=args.scenario,
        bandwidth=args.bandwidth,
        forgetting=args.forgetting,
        checkpoint=None if path is None else str(path),
        start_on_reference=args.start_on_reference,
        reference=args.reference,
        sensing=args.sensing,
    )
    record = args.video is not None
    env = gym.make(
        args.env,
        **job.env_kwargs(),
        render_mode="rgb_array" if record else None,
        width=args.size,
        height=args.size,
    )
    policy = make_policy(args.method, env, shots, seed=args.seed, **job.policy_kwargs())
    if job.sensing != "ideal":
        policy = _measured(policy, job, env)
    n_steps = env.spec.max_episode_steps if env.spec and env.spec.max_episode_steps else 1000
    steps = n_steps if args.steps is None else args.steps
    events = [payload_event(n_steps // 2)] if job.scenario == "payload" else []
    with tqdm(
        total=steps,
        desc=f"rollout {args.env} {args.method}",
        unit="step",
        disable=args.no_progress or not sys.stderr.isatty(),
        leave=False,
    ) as bar:
        ep = rollout(
            env,
            _Ticking(policy, bar),
            seed=args.seed,
            max_steps=steps,
            events=events,
            record=("tracking_error", "reference", "time"),
            render_every=args.frame_skip if record else 0,
            record_states=True,
        )
    env.close()
    rmse = float(np.sqrt(np.mean(ep["tracking_error"] ** 2)))
    extras = "".join(
        f" {name}={getattr(args, name)}"
        for name in ("scenario", "sensing", "reference")
        if getattr(args, name) != field_default(EvaluateConfig, name)
    )
    print(
        f"{args.env} {args.method} split={args.split} seed={args.seed} K={shots}{extras}: {ep.steps} steps, "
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
            title=f"{args.env} ({args.method}{extras})",
            error=ep["tracking_error"],
        )
        print(f"wrote {args.plot}")
    return 0


def write_video(path: Path, frames, fps: int) -> None:
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")  # the suffix picks the format
    if path.suffix.lower() == ".gif":
        imageio.mimsave(tmp, frames, duration=1000 / fps, loop=0)
    else:
        imageio.mimsave(tmp, frames, fps=fps, macro_block_size=1)
    tmp.replace(path)


def tracking_figure(time, reference, state, joint_names, title: str, error=None) -> Any:
    """Reference and joint angle over time, one panel per tracked joint (named as a person would),
    and, given the tracking ``error`` (T, tracked joints), its magnitude on a log scale below (good
    tracking puts the reference and the angle on top of each other) with the RMSE in the title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    n = state.shape[1]
    rows = n + (error is not None)
    fig, axes = plt.subplots(rows, 1, figsize=(7, 2.4 * rows), sharex=True, squeeze=False)
    for j, ax in enumerate(axes[:n, 0]):
        ax.plot(time, reference[:, j], "k--", label="reference")
        ax.plot(time, state[:, j], label="joint angle")
        ax.set_ylabel(f"{joint_names[j]} angle (rad)")
    if error is not None:
        err = np.abs(np.asarray(error, dtype=np.float64).reshape(len(time), -1))
        rmse = float(np.sqrt(np.mean(err**2)))
        title = f"{title}: tracking RMSE {rmse:.2e} rad"
        ax = axes[n, 0]
        floor = np.finfo(np.float64).tiny  # an exact zero has no place on a log axis
        for j in range(err.shape[1]):
            ax.semilogy(time, np.maximum(err[:, j], floor), label=joint_names[j], lw=1)
        positive = err[err > 0]
        if positive.size:
            ax.set_ylim(max(positive.min(), positive.max() * 1e-6) / 2, positive.max() * 2)
        ax.set_ylabel("|tracking error| (rad)")
        if err.shape[1] > 1:
            ax.legend(loc="upper right")
    axes[0, 0].set_title(title)
    axes[0, 0].legend(loc="upper right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    return fig


def plot_tracking(path: Path, time, reference, state, joint_names, title: str, error=None) -> None:
    """:func:`tracking_figure` as a PNG at ``path`` (written to a temporary name, then renamed)."""
    import matplotlib.pyplot as plt

    fig = tracking_figure(time, reference, state, joint_names, title, error)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
