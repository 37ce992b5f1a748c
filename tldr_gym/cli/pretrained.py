"""``tldr-gym pretrained``: the models shipped with tldr-gym and the errors they reached."""

from __future__ import annotations

import argparse


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "pretrained",
        help="list the shipped models (use them with --checkpoints pretrained): env, method, folder and "
        "the tracking error each reached when it was made",
    )
    p.add_argument("--env", default=None, help="only this env (e.g. tldr_gym/TwoLinkArm-v0 or TwoLinkArm-v0)")
    p.set_defaults(func=list_pretrained)


def _error(entry: dict) -> str:
    if not entry:
        return "not documented"
    rmse = entry.get("median_rmse")
    after = entry.get("median_rmse_after_adaptation", entry.get("median_steady_rmse"))
    which = "after adaptation" if "median_rmse_after_adaptation" in entry else "steady"
    shots = f", K = {entry['shots']}" if "shots" in entry else ""
    return (
        f"median RMSE {rmse:.2e} rad ({which} {after:.2e}) over {entry.get('episodes')} "
        f"{entry.get('split')} episodes{shots}"
    )


def list_pretrained(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tldr_gym import pretrained

    shipped = pretrained.available()
    if args.env is not None:
        env_id = pretrained.env_id(args.env)
        shipped = [(e, m) for e, m in shipped if e == env_id]
    index = pretrained.index()
    cwd = Path.cwd()
    for env_id, method in shipped:
        folder = pretrained.path(env_id, method)
        shown = folder.relative_to(cwd) if folder.is_relative_to(cwd) else folder
        print(f"{env_id:<24} {method:<13} {_error(index.get((env_id, method), {}))}\n{'':<38} {shown}")
    print(
        f"\n{len(shipped)} models; run one with --checkpoints pretrained, e.g. "
        "tldr-gym rollout --env tldr_gym/TwoLinkArm-v0 --method tldr-rb --checkpoints pretrained"
    )
    return 0
