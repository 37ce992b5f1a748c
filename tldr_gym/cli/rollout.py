"""``tldr-gym rollout``: one episode of an env under a policy, recorded as a video or GIF."""

from __future__ import annotations

import argparse
from pathlib import Path

POLICIES = ("random", "pd")  # plus every benchmark method (tldr_gym.evaluation.names.METHODS)


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rollout", help="run one episode and record it as a video (.mp4) or GIF (.gif)")
    p.add_argument("--env", required=True, help="a registered id, e.g. tldr_gym/Acrobot-v0")
    from tldr_gym.evaluation.names import METHODS

    methods = tuple(dict.fromkeys(POLICIES + METHODS))
    p.add_argument("--method", default="pd", help=f"the policy: one of {', '.join(methods)} (default pd)")
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="the method's checkpoint directory (learned methods; model.zip inside for sac/ppo)")
    p.add_argument("--shots", type=int, default=None, help="adaptation shots K (default 2r)")
    p.add_argument("--bandwidth", type=float, default=5.0, help="error-dynamics bandwidth, rad/s (default 5)")
    p.add_argument("--split", default="test", help="parameter split: train, test or ood (default test)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=None, help="steps to run (default: the full episode)")
    p.add_argument("--video", type=Path, default=None, help="output .mp4 or .gif")
    p.add_argument("--frame-skip", type=int, default=4, help="record every n-th step (default 4: 25 fps)")
    p.add_argument("--size", type=int, default=320, help="frame width and height in pixels")
    p.add_argument("--plot", type=Path, default=None, help="a PNG of reference against state")
    p.set_defaults(func=rollout_command)


def rollout_command(args: argparse.Namespace) -> int:
    import numpy as np

    from tldr_gym.envs import env_class
    from tldr_gym.physics.parameters import check_split

    from tldr_gym.evaluation.names import LEARNED_METHODS, METHODS, RL_METHODS

    env_class(args.env)
    check_split(args.split)
    methods = tuple(dict.fromkeys(POLICIES + METHODS))
    if args.method not in methods:
        raise ValueError(f"unknown method {args.method!r}; valid methods are {', '.join(methods)}")
    if args.method in LEARNED_METHODS + RL_METHODS and args.checkpoint is None:
        raise ValueError(f"method {args.method!r} needs --checkpoint DIR")
    if args.video is not None and args.video.suffix.lower() not in (".mp4", ".gif"):
        raise ValueError(f"--video must end in .mp4 or .gif, got {str(args.video)!r}")
    if args.frame_skip < 1 or args.size < 16:
        raise ValueError(f"need --frame-skip >= 1 and --size >= 16, got {args.frame_skip} and {args.size}")

    controller = None
    if args.method not in ("random", "pd"):
        shots = args.shots if args.shots is not None else 2 * env_class(args.env).make_system(9.81).rank
        controller = (shots, args.checkpoint, args.bandwidth)
    result = run_episode(args.env, args.method, args.split, args.seed, args.steps, args.video is not None,
                         args.frame_skip, args.size, controller)
    rmse = float(np.sqrt(np.mean(result["tracking_error"] ** 2)))
    print(f"{args.env} {args.method} split={args.split} seed={args.seed}: {len(result['time'])} steps, "
          f"tracking RMSE {rmse:.4f} rad, return {result['return']:.2f}")
    if args.video is not None:
        write_video(args.video, result["frames"], fps=max(1, round(100 / args.frame_skip)))
        print(f"wrote {args.video}")
    if args.plot is not None:
        plot_tracking(args.plot, result, title=f"{args.env} ({args.method})")
        print(f"wrote {args.plot}")
    return 0


def pd_gains(env) -> tuple[float, float]:
    """PD gains with a 3 rad/s closed-loop bandwidth at the nominal pivot inertia."""
    system = env.unwrapped.system
    inertia = float(system.mass_matrix(system.distribution.mean(), [0.0] * env.unwrapped.n_dof)[..., -1, -1])
    omega = 3.0
    return inertia * omega**2, inertia * 2 * omega


def run_episode(env_id, method, split, seed, steps, record, frame_skip=4, size=320, controller=None):
    import gymnasium as gym
    import numpy as np

    from tldr_gym.envs import state_from_observation

    env = gym.make(env_id, split=split, render_mode="rgb_array" if record else None, width=size, height=size)
    obs, info = env.reset(seed=seed)
    u = env.unwrapped
    rng = np.random.default_rng(seed)
    limits = np.asarray(u.torque_limits)
    tracked, actuated = list(u.tracked_joints), list(u.system.actuated)
    kp, kd = pd_gains(env)
    policy = None
    if controller is not None:  # a benchmark method (tldr_gym.evaluation.methods)
        from tldr_gym.evaluation.methods import make_policy

        shots, checkpoint, bandwidth = controller
        policy = make_policy(method, env, shots, bandwidth=bandwidth, checkpoint=checkpoint)
        policy.reset(info)
    frames, times, states, refs, errors, total = [], [], [], [], [], 0.0
    n_steps = steps if steps is not None else env.spec.max_episode_steps
    for k in range(n_steps):
        if record and k % frame_skip == 0:
            frames.append(env.render())
        if policy is not None:
            action = policy.act(obs)
        elif method == "random":
            action = rng.uniform(-limits, limits)
        else:
            q, qd = state_from_observation(obs, u.n_dof)
            ref = obs[3 * u.n_dof :].reshape(3, -1)
            tau = np.zeros(u.n_dof)
            tau[tracked] = kp * (ref[0] - q[tracked]) + kd * (ref[1] - qd[tracked])
            action = tau[actuated]
        obs, reward, terminated, truncated, info = env.step(action)
        if policy is not None:
            policy.observe(info)
        total += reward
        times.append(info["time"])
        states.append(u.state[0][tracked])
        refs.append(info["reference"][0])
        errors.append(info["tracking_error"])
        if terminated or truncated:
            break
    env.close()
    return {
        "frames": frames,
        "time": np.array(times),
        "state": np.array(states),
        "reference": np.array(refs),
        "tracking_error": np.array(errors),
        "return": total,
    }


def write_video(path: Path, frames, fps: int) -> None:
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        imageio.mimsave(path, frames, duration=1000 / fps, loop=0)
    else:
        imageio.mimsave(path, frames, fps=fps, macro_block_size=1)


def plot_tracking(path: Path, result, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = result["state"].shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(7, 2.4 * n), sharex=True, squeeze=False)
    for j, ax in enumerate(axes[:, 0]):
        ax.plot(result["time"], result["reference"][:, j], "k--", label="reference")
        ax.plot(result["time"], result["state"][:, j], label="joint angle")
        ax.set_ylabel(f"tracked joint {j + 1} (rad)")
    axes[0, 0].set_title(title)
    axes[0, 0].legend(loc="upper right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
