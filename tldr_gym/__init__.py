"""tldr-gym: task-linear deep representations for adaptive control.

Importing the package registers its Gymnasium envs (``tldr_gym/Pendulum-v0``,
``tldr_gym/Acrobot-v0``, ``tldr_gym/TwoLinkArm-v0``).
"""

import os

# Offscreen rendering on machines without a display; set MUJOCO_GL yourself to override.
if "DISPLAY" not in os.environ:
    os.environ.setdefault("MUJOCO_GL", "egl")

from tldr_gym import _moved
from tldr_gym.envs import register_envs

__version__ = "0.1.0"

register_envs()
_moved.install()  # the import paths of the layout before 0.2, deprecated
