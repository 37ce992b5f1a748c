"""The ``tldr-gym`` command line: one module per group of subcommands.

Each module in :data:`COMMAND_MODULES` has ``add_commands(subparsers)``, which adds its
subcommands and sets ``func`` on each; heavy imports happen inside the ``func``, so
``tldr-gym --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMAND_MODULES = (
    "tldr_gym.cli.envs",
    "tldr_gym.cli.meta",
    "tldr_gym.cli.rollout",
    "tldr_gym.cli.control",
    "tldr_gym.cli.tune",
    "tldr_gym.cli.pretrained",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tldr-gym",
        description="Task-linear deep representations for adaptive control: envs, meta-learners, "
        "controllers and benchmarks.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMAND_MODULES:
        importlib.import_module(module).add_commands(sub)
    return parser


def _terminate(signum, frame):
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    import signal
    import threading

    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # the subcommand's usage, not the top-level one, names what it did not recognise
        sub = parser._subparsers._group_actions[0].choices[args.command]  # type: ignore[union-attr,index]
        sub.error(f"unrecognized arguments: {' '.join(extra)}")
    if threading.current_thread() is threading.main_thread():
        # SIGTERM unwinds like Ctrl-C, so worker pools and partial results are cleaned up
        signal.signal(signal.SIGTERM, _terminate)
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:  # bad input: a clear message, not a traceback
        print(f"tldr-gym {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader went away (`tldr-gym pretrained | head`): stop quietly
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 0


if __name__ == "__main__":
    sys.exit(main())
