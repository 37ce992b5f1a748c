"""Regenerate the paper's Figures 1-3 for the dipole and the acrobot into docs/results/.

    .venv/bin/python scripts/reproduce_paper.py [--out docs/results] [--systems dipole acrobot] [--quick] [--overwrite]

Same as ``tldr-gym paper`` (every option of it), whose default ``--out`` is ``runs/paper``: this
script (and the commands below) are what write docs/results. The few-shot runs compare every method
that applies to the system (has a preset for it: tldr-rb on the acrobot, not on the dipole). The
full budget takes about 15-20 minutes on 2 shared cores (one torch thread); ``--quick`` draws every
figure on a tiny budget in about a minute (a smoke test, not results); ``--steps N`` sets every
method's training steps and caps the L-BFGS iterations at N. A rerun of the committed
configuration redoes it in place; another (``--seed``) is refused unless ``--overwrite``.

Figure 3 (``<system>/identification.*``) fits ``P`` from s = r known training tasks (the paper's
setting; drawn with ``--seed``) and, for comparison, from all nine. One system alone:

    .venv/bin/tldr-gym identify --system dipole --known-tasks r all --out docs/results/dipole

Identification on the envs' shipped models (``docs/results/identification/``):

    .venv/bin/tldr-gym identify --env tldr_gym/TwoLinkArm-v0 --known-tasks r all \
        --out docs/results/identification/TwoLinkArm-v0
"""

import sys

from tldr_gym.cli import main

if __name__ == "__main__":
    argv = sys.argv[1:]
    sys.exit(main(["paper", *([] if any(a.startswith("--out") for a in argv) else ["--out", "docs/results"]), *argv]))
