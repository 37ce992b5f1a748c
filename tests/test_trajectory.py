"""The swing-up planner: a model's forward dynamics stepped as the envs step, and iLQR on them."""

import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from tldr_gym.controllers.adaptation import TrueModel
from tldr_gym.controllers.swingup import ModelDynamics, swingup_controller
from tldr_gym.controllers.trajectory import ModelPlant, ilqr
from tldr_gym.evaluation.swingup import run_swingup_episode


def _oracle(env_id, seed=0):
    env = gym.make(env_id, split="test")
    _, info = env.reset(seed=seed)
    system = env.unwrapped.system
    model = TrueModel(system.features, system.weights(system.distribution.mean()))
    model.reset(info)
    base = env.unwrapped
    return env, model, ModelPlant(model, base.n_dof, tuple(base.system.actuated), base.dt)


@pytest.mark.numeric
def test_the_true_models_plant_steps_as_the_simulator():
    env, _, plant = _oracle("tldr_gym/AcrobotSwingup-v0", seed=2)
    base = env.unwrapped
    rng = np.random.default_rng(1)
    for _ in range(5):
        q, qd, u = rng.uniform(-math.pi, math.pi, 2), rng.normal(0, 3, 2), rng.uniform(-30, 30, 1)
        base.data.qpos[:], base.data.qvel[:] = q, qd
        mujoco.mj_forward(base.model, base.data)
        env.step(u)
        # the closed form inverts the same dynamics MuJoCo integrates (V* w* equals its joint torque
        # to rounding): accelerations of order 100 agree to ~1e-12, states after dt to ~1e-14
        np.testing.assert_allclose(
            plant.step(np.concatenate([q, qd])[None], u[None])[0], np.concatenate(base.state), rtol=0, atol=1e-9
        )


@pytest.mark.numeric
def test_jacobians_are_the_discretised_linearisation():
    env, model, plant = _oracle("tldr_gym/AcrobotSwingup-v0", seed=4)
    base = env.unwrapped
    goal = np.array([math.pi, 0.0, 0.0, 0.0])
    a, b = plant.jacobians(goal[None], np.zeros((1, 1)))
    ac, bc = ModelDynamics(model, 2).linearisation(goal[:2], (1,))
    dt, eye = base.dt, np.eye(2)
    a21, a22, b2 = ac[2:, :2], ac[2:, 2:], bc[2:]
    expected_a = np.block([[eye + dt * dt * a21, dt * (eye + dt * a22)], [dt * a21, eye + dt * a22]])
    # both central differences of smooth functions (steps 1e-5 and 1e-4): truncation below 1e-8,
    # rounding below 1e-10 on entries of order 1
    np.testing.assert_allclose(a[0], expected_a, rtol=0, atol=1e-6)
    np.testing.assert_allclose(b[0], np.vstack([dt * dt * b2, dt * b2]), rtol=0, atol=1e-6)


def test_ilqr_plans_the_pendulum_up_within_its_torque_limit():
    env, _, plant = _oracle("tldr_gym/PendulumSwingup-v0", seed=0)
    base = env.unwrapped
    x0 = np.concatenate(base.state)
    goal = np.array([math.pi, 0.0])
    steps = 400
    q = np.zeros((steps, 2, 2))
    q[:] = np.diag([0.1, 0.01])
    q[-100:] = np.diag([100.0, 10.0])
    limit = np.array(base.torque_limits)
    warm = np.sin(np.arange(steps) * 0.05)[:, None]
    first = ilqr(plant, x0, warm, goal, q, 0.01 * np.eye(1), np.diag([1e3, 1e2]), limit, iterations=1)
    plan = ilqr(plant, x0, warm, goal, q, 0.01 * np.eye(1), np.diag([1e3, 1e2]), limit, iterations=100)
    assert plan.cost < first.cost and np.all(np.abs(plan.controls) <= limit)
    error = plan.states[-1] - goal
    assert abs(error[0]) < 0.05 and abs(error[1]) < 0.2  # the plan arrives, at a limit below m g l_c
    assert plan.controls.shape == (steps, 1) and plan.gains.shape == (steps, 1, 2)


def test_a_plan_from_a_state_the_model_cannot_step_is_no_plan():
    env, _, _ = _oracle("tldr_gym/AcrobotSwingup-v0")
    broken = TrueModel(lambda x: np.full(x.shape[:-1] + (2, 12), np.nan), np.zeros(12))
    plant = ModelPlant(broken, 2, (1,), 0.01)
    plan = ilqr(plant, np.zeros(4), np.zeros((10, 1)), np.array([math.pi, 0, 0, 0]), np.eye(4), np.eye(1),
                np.eye(4), np.array([30.0]), iterations=5)  # fmt: skip
    assert not math.isfinite(plan.cost) and plan.iterations == 0


@pytest.mark.slow
def test_the_oracle_swings_the_acrobot_up_by_planning():
    """One planned acrobot episode: TVLQR holds the run on the plan (measured deviations ~1e-4
    rad) far inside the 0.1 rad goal tolerance, so rounding differences cannot decide it."""
    env = gym.make("tldr_gym/AcrobotSwingup-v0", split="test")
    base = env.unwrapped
    system = base.system
    controller = swingup_controller(env, TrueModel(system.features, system.weights(system.distribution.mean())))
    assert controller.strategy == "plan"
    episode = run_swingup_episode(env, controller, seed=0)
    assert episode["time_to_upright"] < 8.0 and controller.plans >= 1 and episode["fallbacks"] == 0
