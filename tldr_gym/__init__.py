"""tldr-gym: task-linear deep representations for adaptive control.

Importing the package registers its Gymnasium envs (``tldr_gym/Pendulum-v0``,
``tldr_gym/Acrobot-v0``, ``tldr_gym/TwoLinkArm-v0``).

Its packages, each importing only from those below it (``.importlinter``):

- :mod:`tldr_gym.cli`: the ``tldr-gym`` command;
- :mod:`tldr_gym.benchmark` (the control suite) and :mod:`tldr_gym.paper` (the paper's experiments);
- :mod:`tldr_gym.training`: data from env episodes, models and RL baselines trained for an env,
  tuning, identification;
- :mod:`tldr_gym.evaluation`: the rollout loops, the evaluate harness, metrics and reports;
- :mod:`tldr_gym.policies`: the method registry (``make_policy``) and every policy;
- :mod:`tldr_gym.controllers`: computed torque, PFL, online adaptation, estimators;
- :mod:`tldr_gym.pretrained`: the shipped models and their loader;
- :mod:`tldr_gym.meta`: the meta-learners and their checkpoints;
- :mod:`tldr_gym.envs`: the MuJoCo envs; :mod:`tldr_gym.physics`: the closed-form physics.
"""

import os

# Offscreen rendering on machines without a display; set MUJOCO_GL yourself to override.
if "DISPLAY" not in os.environ:
    os.environ.setdefault("MUJOCO_GL", "egl")

from tldr_gym import _moved
from tldr_gym.envs import register_envs

__version__ = "0.2.0"

register_envs()
_moved.install()  # the import paths of the layout before 0.2, deprecated
