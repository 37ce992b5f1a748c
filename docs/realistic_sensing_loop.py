"""Your own control loop in realistic sensing: the controller sees only what a robot measures.

Run: python docs/realistic_sensing_loop.py (tests/test_realistic_sensing.py runs it too)."""

import gymnasium as gym
import numpy as np

from tldr_gym import pretrained
from tldr_gym.controllers import adaptive_controller
from tldr_gym.envs import measured_info

env = gym.make("tldr_gym/TwoLinkArm-v0", sensing="realistic")  # encoders, noise, actuator errors
ctrl = adaptive_controller(env, pretrained.load("TwoLinkArm-v0", "tldr"))  # senses as env does
obs, info = env.reset(seed=0)
ctrl.reset(measured_info(info))
errors = []
for _ in range(1000):
    obs, reward, terminated, truncated, info = env.step(ctrl(obs))
    ctrl.observe(measured_info(info))  # it estimates its transitions from the measurements itself
    errors.append(info["tracking_error"])  # scoring reads the ground truth; the controller never does
print(f"adapted: {ctrl.model.adapted}, steady RMSE: {np.sqrt(np.mean(np.square(errors[500:]))):.4f} rad")
