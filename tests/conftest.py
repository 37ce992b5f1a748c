import os

os.environ.setdefault("MUJOCO_GL", "egl")

import tldr_gym  # noqa: E402,F401  (registers the envs)
from tldr_gym.envs import ENV_IDS  # noqa: E402

ALL_ENV_IDS = tuple(ENV_IDS)
