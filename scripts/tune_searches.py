"""Rerun the hyper-parameter searches committed under docs/results/tuning/ (their only writer).

    .venv/bin/python scripts/tune_searches.py --envs Pendulum-v0 --methods maml --trials 24 [--overwrite]

Each search is ``tldr-gym tune --env tldr_gym/<Env> --method <M> --trials N --out
docs/results/tuning/<Env>/<M>``. The studies' journals are not committed, so a committed folder
cannot be resumed: ``tune`` refuses it unless ``--overwrite`` (passed on when given), which
replaces its ``best.json``, ``trials.csv`` and ``tuning.png``. ``--write-tuned`` also writes the
chosen configs into the package (``tldr_gym/training/tuned``). A search of your own goes under
``runs/``: ``tldr-gym tune ... --out runs/tuning/<Env>/<M>``.
"""

from __future__ import annotations

import argparse
import sys

from tldr_gym.cli import main as cli

DOCS = "docs/results/tuning"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", nargs="+", required=True, metavar="ENV", help="env names, e.g. Pendulum-v0")
    p.add_argument("--methods", nargs="+", required=True, metavar="M", help="tldr, maml, anil or coda")
    p.add_argument("--trials", type=int, default=24)
    p.add_argument("--overwrite", action="store_true", help="replace the committed results of each search")
    p.add_argument("--write-tuned", action="store_true", help="write the chosen configs into the package")
    args = p.parse_args(argv)
    for env in args.envs:
        for method in args.methods:
            argv_ = ["tune", "--env", f"tldr_gym/{env}", "--method", method, "--trials", str(args.trials)]
            argv_ += ["--out", f"{DOCS}/{env}/{method}", "--no-progress"]
            argv_ += ["--overwrite"] * args.overwrite + ["--write-tuned"] * args.write_tuned
            rc = cli(argv_)
            if rc:
                return rc
    return 0


if __name__ == "__main__":
    sys.exit(main())
