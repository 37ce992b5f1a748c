"""Regenerate the paper's Figures 1-3 for the dipole and the acrobot into docs/results/.

    .venv/bin/python scripts/reproduce_paper.py [--out docs/results] [--systems dipole acrobot]

Same as ``tldr-gym paper``. About 10 minutes on 2 shared cores (one torch thread).
"""

import sys

from tldr_gym.cli import main

if __name__ == "__main__":
    sys.exit(main(["paper", *sys.argv[1:]]))
