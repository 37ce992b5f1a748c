import os

os.environ.setdefault("MUJOCO_GL", "egl")

import torch

# Two pytest-xdist workers share two cores: more torch threads per worker only oversubscribe.
torch.set_num_threads(1)

import tldr_gym  # noqa: E402,F401  (registers the envs)
from tldr_gym.envs import ENV_IDS  # noqa: E402

ALL_ENV_IDS = tuple(ENV_IDS)

#: realistic sensing with every error off (32-bit encoders, no noise, exact actuators, no delay):
#: the measurements are the state, the commanded torques the ones that act
EXACT_SENSING = {
    "sensing": "realistic",
    "encoder_bits": 32,
    "angle_noise": 0.0,
    "velocity_noise": 0.0,
    "torque_gain_error": 0.0,
    "torque_noise": 0.0,
}
