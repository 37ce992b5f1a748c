"""Meta-training data collected from the envs."""

import numpy as np
import pytest

from tldr_gym.physics import acrobot
from tldr_gym.training.transitions import env_tasks


@pytest.mark.parametrize(
    "env_id,rows,m",
    [
        ("tldr_gym/Acrobot-v0", "elbow", 1),
        ("tldr_gym/Acrobot-v0", "both", 2),
        ("tldr_gym/Pendulum-v0", "elbow", 1),
        ("tldr_gym/TwoLinkArm-v0", "both", 2),
    ],
)
def test_env_tasks_match_closed_form(env_id, rows, m):
    from tldr_gym.envs import env_class

    tasks = env_tasks(env_id, 2, 150, seed=1, rows=rows)
    system = env_class(env_id).make_system(9.81)
    if env_id.endswith("Acrobot-v0") and rows == "elbow":
        system = acrobot(damping=True, rows="elbow")
    assert len(tasks) == 2
    for t in tasks:
        assert t.x.shape == (150, system.input_dim) and t.y.shape == (150, m)
        np.testing.assert_allclose(system.features(t.x) @ t.true_weights, t.y, atol=1e-9)
    if rows == "both" and env_id.endswith("Acrobot-v0"):
        np.testing.assert_array_equal(tasks[0].y[:, 0], 0.0)  # the passive row is data
    again = env_tasks(env_id, 2, 150, seed=1, rows=rows)
    np.testing.assert_array_equal(tasks[1].x, again[1].x)
    assert not np.array_equal(tasks[0].x, tasks[1].x)


def test_env_tasks_bad_input():
    with pytest.raises(ValueError, match="valid envs"):
        env_tasks("tldr_gym/Cartpole-v0", 1, 10, 0)
    with pytest.raises(ValueError, match="steps_per_task"):
        env_tasks("tldr_gym/Pendulum-v0", 1, 0, 0)
