"""Controllers: python-control gains, exact tracking with the true model, PFL, adaptation, fallback."""

import gymnasium as gym
import numpy as np
import pytest
from conftest import ALL_ENV_IDS

from tldr_gym.controllers import (
    FixedModel,
    GradientModel,
    LinearPredictor,
    LinearRLSModel,
    TorqueFunction,
    TrackingController,
    design_gains,
)
from tldr_gym.controllers.baselines import classical_controller, make_controller, weight_prior
from tldr_gym.evaluation.loop import rollout
from tldr_gym.policies.policy import ControllerPolicy

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")


def run_episode(env, controller, seed, max_steps=None):
    """One episode through the package's rollout loop: tracking errors, applied torques, diverged."""
    ep = rollout(env, ControllerPolicy(controller), seed=seed, max_steps=max_steps)
    return {"errors": ep["tracking_error"], "torques": ep["applied_torque"], "diverged": ep.diverged}


def rmse(e):
    return float(np.sqrt(np.mean(np.square(e))))


# -- gains ----------------------------------------------------------------------------------
def test_lqr_gains_are_the_analytic_riccati_solution():
    import control

    w = 7.0
    g = design_gains(3, bandwidth=w)
    # control.lqr's float64 Riccati solve vs the closed form: measured 6e-16 relative, rtol 1e-7 is wide
    np.testing.assert_allclose(g.kp, w**2)
    np.testing.assert_allclose(g.kd, 2 * w)
    # a double pole: eig of the defective matrix is off by ~sqrt(eps) * w (measured 1.1e-7), hence 1e-5
    np.testing.assert_allclose(g.closed_loop_poles(), -w, atol=1e-5)
    # explicit weights: K = (sqrt(qp / r), sqrt((qv + 2 sqrt(qp r)) / r)) for a double integrator
    qp, qv, r = 4.0, 3.0, 0.5
    g = design_gains(1, weights=(qp, qv, r))  # Riccati vs closed form as above (measured 5e-16)
    np.testing.assert_allclose(g.kp, np.sqrt(qp / r))
    np.testing.assert_allclose(g.kd, np.sqrt((qv + 2 * np.sqrt(qp * r)) / r))
    # the LQR cost x0' S x0 is achieved by the closed loop (dm_control's lqr test)
    a, b = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])
    _, s, _ = control.lqr(a, b, np.diag([qp, qv]), np.array([[r]]))
    x0, k = np.array([1.0, -0.5]), np.array([[g.kp[0], g.kd[0]]])
    acl, cost, x, dt = a - b @ k, 0.0, x0.copy(), 1e-4
    for _ in range(200_000):
        u = -(k @ x)
        cost += (x @ np.diag([qp, qv]) @ x + r * u @ u) * dt
        x = x + dt * (acl @ x)
    # forward Euler's O(dt |lambda|) = 2e-4 error, not round-off (measured 6e-5 relative): 2e-3 is safe
    assert cost == pytest.approx(x0 @ s @ x0, rel=2e-3)


def test_pole_placement_puts_the_poles():
    g = design_gains(2, bandwidth=6.0, method="place", damping_ratio=0.5)
    poles = np.sort_complex(g.closed_loop_poles()[0])
    expected = np.sort_complex(6.0 * np.array([-0.5 + 1j * np.sqrt(0.75), -0.5 - 1j * np.sqrt(0.75)]))
    # distinct poles (well-conditioned eig) from acker's float64 solve: measured 9e-16, 1e-8 is wide
    np.testing.assert_allclose(poles, expected, atol=1e-8)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"method": "hinf"}, "valid methods are lqr, place"),
        ({"bandwidth": -1.0}, "bandwidth"),
        ({"weights": (1.0, -1.0, 1.0)}, "weights"),
    ],
)
def test_bad_gain_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        design_gains(1, **kwargs)


# -- tracking with the true model -----------------------------------------------------------
@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
@pytest.mark.parametrize("split", ["test", "ood"])
def test_oracle_tracks_to_numerical_precision_after_the_transient(env_id, split):
    env = gym.make(env_id, split=split)
    out = run_episode(env, classical_controller("oracle", env), seed=3, max_steps=400)
    e = out["errors"]
    assert not out["diverged"]
    assert rmse(e[:20]) > 1e-3  # the start offset is a real error...
    assert rmse(e[250:]) < 1e-4  # ...that the exact model removes


def test_midpoint_velocity_reference_removes_the_sampling_error():
    env = gym.make("tldr_gym/TwoLinkArm-v0", split="test")
    errs = {}
    for dt in (0.0, env.unwrapped.dt):
        ctrl = classical_controller("oracle", env)
        ctrl.sample_time = dt
        errs[dt] = rmse(run_episode(env, ctrl, seed=5, max_steps=400)["errors"][250:])
    assert errs[env.unwrapped.dt] < 0.05 * errs[0.0]


@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_model_error_shows_out_of_range_and_adaptation_removes_it(env_id):
    env = gym.make(env_id, split="ood")
    r = {
        m: rmse(run_episode(env, classical_controller(m, env), seed=11, max_steps=400)["errors"][200:])
        for m in ("oracle", "nominal", "pd", "regressor")
    }
    assert r["oracle"] < 1e-4
    assert r["regressor"] < 0.2 * r["nominal"]
    assert min(r["nominal"], r["pd"]) > 10 * r["oracle"]


def test_pfl_solves_the_passive_row_exactly_with_the_true_model():
    env = gym.make("tldr_gym/Acrobot-v0", split="test")
    base = env.unwrapped
    obs, info = env.reset(seed=2)
    ctrl = classical_controller("oracle", env)
    ctrl.reset(info)
    for _ in range(30):
        q, qd = base.state
        tau = ctrl.act(q, qd, info["reference"])
        # closed form: M a + h = (0, tau2) with a2 the commanded elbow acceleration
        m, h = base.system.mass_matrix(base.params, q), base.system.bias(base.params, q, qd)
        obs, _, _, _, info = env.step(tau)
        a = info["qacc"]
        # closed-form M, h vs MuJoCo's forward dynamics, float64 on torques ~2 N m with cond(M) ~ 60:
        # round-off ~1e-13 (measured 7e-15); 1e-9 leaves margin on any CPU
        np.testing.assert_allclose(m[0] @ a + h[0], 0.0, atol=1e-9)
        np.testing.assert_allclose(m[1] @ a + h[1], tau[0], atol=1e-9)
        ctrl.observe(info)


# -- adaptation ----------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_regressor_least_squares_recovers_the_true_weights(env_id):
    env = gym.make(env_id, split="ood")
    ctrl = classical_controller("regressor", env, forgetting=1.0)
    run_episode(env, ctrl, seed=4, max_steps=300)
    w_true = env.unwrapped.true_weights
    w_hat = ctrl.model.predictor.weights
    assert ctrl.model.adapted
    # an estimate from 300 steps of closed-loop data: the tolerance is the estimator's accuracy, not round-off
    np.testing.assert_allclose(w_hat, w_true, rtol=2e-2, atol=2e-3)


def test_least_squares_at_k_shots_is_exact_on_linear_data():
    rng = np.random.default_rng(0)
    w_true = np.array([1.0, -2.0, 0.5])

    def feats(x):
        return np.stack([x[:, :3], x[:, 1:4]], axis=1)  # (N, 2, 3)

    model = LinearRLSModel(feats, np.zeros(3), 1e6 * np.eye(3), shots=4, forgetting=0.9)
    xs = rng.normal(size=(10, 4))
    for i, x in enumerate(xs):
        model.observe(x, feats(x[None])[0] @ w_true)
        assert model.adapted == (i >= 3)
    # exact data: only the prior 1e6 * I pulls the estimate (by ~1e-6), far above round-off
    np.testing.assert_allclose(model.predictor.weights, w_true, atol=1e-5)
    model.reset()
    np.testing.assert_array_equal(model.predictor.weights, 0.0)  # bitwise: reset restores the prior mean


def test_rls_forgetting_tracks_a_weight_change():
    rng = np.random.default_rng(1)

    def feats(x):
        return x[:, None, :]

    fast = LinearRLSModel(feats, np.zeros(2), np.eye(2), shots=3, forgetting=0.95, reset_factor=None)
    slow = LinearRLSModel(feats, np.zeros(2), np.eye(2), shots=3, forgetting=1.0, reset_factor=None)
    resetting = LinearRLSModel(feats, np.zeros(2), np.eye(2), shots=3, forgetting=1.0)
    for t in range(400):
        w = np.array([1.0, 1.0]) if t < 200 else np.array([2.0, 0.0])
        x = rng.normal(size=2)
        for m in (fast, slow, resetting):
            m.observe(x, np.array([x @ w]))
    err = {
        name: np.abs(m.predictor.weights - [2.0, 0.0]).max()
        for name, m in (("fast", fast), ("slow", slow), ("resetting", resetting))
    }
    assert err["fast"] < 1e-3 < err["slow"]
    # covariance resetting re-learns the abrupt change even without forgetting
    assert resetting.n_resets >= 1 and err["resetting"] < 1e-3


def test_gradient_model_adapts_on_the_first_k_transitions_then_every_n():
    calls = []

    def adapt(x, y):
        calls.append((x.copy(), y.copy()))
        return TorqueFunction(lambda z: np.full((len(z), 1), float(len(calls))))

    prior = TorqueFunction(lambda z: np.zeros((len(z), 1)))
    model = GradientModel(prior, adapt, shots=3, readapt_every=5, window=4)
    for t in range(14):
        model.observe(np.full(4, float(t)), np.array([t]))
    assert [len(c[0]) for c in calls] == [3, 4, 4]
    # bitwise: the windows are copies of the observed values, the predictor a constant
    np.testing.assert_array_equal(calls[0][0][:, 0], [0, 1, 2])
    np.testing.assert_array_equal(calls[1][0][:, 0], [4, 5, 6, 7])
    assert model.predictor.predict(np.zeros((1, 4)))[0, 0] == 3.0
    model.reset()
    assert not model.adapted and model.predictor is prior


# -- bad input and the fallback -------------------------------------------------------------
@pytest.mark.parametrize("env_id", ALL_ENV_IDS)
def test_non_finite_model_output_falls_back_to_pd_and_is_counted(env_id):
    env = gym.make(env_id, split="test")
    base = env.unwrapped
    truth = LinearPredictor(base.system.features, base.system.weights(base.system.distribution.mean()))

    def sometimes_nan(x):
        y = truth.predict(x)
        if np.sin(1000 * x[0, 0]) > 0.5:  # state-dependent, about a third of the steps
            y = y * np.nan
        return y

    ctrl = make_controller(env, FixedModel(TorqueFunction(sometimes_nan)))
    out = run_episode(env, ctrl, seed=0, max_steps=200)  # the env raises on a NaN action
    assert 10 < ctrl.fallbacks < 190
    assert np.all(np.isfinite(out["torques"]))
    assert rmse(out["errors"]) < 0.2


def test_wrong_state_shape_raises():
    env = gym.make("tldr_gym/TwoLinkArm-v0")
    ctrl = classical_controller("nominal", env)
    ref = np.zeros((3, 2))
    with pytest.raises(ValueError, match="shape"):
        ctrl.act(np.zeros(3), np.zeros(2), ref)
    with pytest.raises(ValueError, match="shape"):
        ctrl.act(np.zeros(2), np.zeros(2), np.zeros((3, 1)))
    with pytest.raises(ValueError, match="observation must have shape"):
        ctrl.act_observation(np.zeros(7))
    with pytest.raises(ValueError, match="valid methods are oracle, nominal, pd, regressor"):
        classical_controller("magic", env)


def test_act_from_observation_matches_act_from_state():
    env = gym.make("tldr_gym/Acrobot-v0")
    obs, info = env.reset(seed=1)
    a = classical_controller("nominal", env)
    b = classical_controller("nominal", env)
    q, qd = env.unwrapped.state
    # the same law on angles recovered by arctan2(sin q, cos q): q to ~1 ulp, torque to ~1e-15 (measured 0)
    np.testing.assert_allclose(a.act_observation(obs), b.act(q, qd, info["reference"]), atol=1e-12)


def test_weight_prior_is_seeded():
    env = gym.make("tldr_gym/Pendulum-v0")
    m1, c1 = weight_prior(env.unwrapped.system)
    m2, c2 = weight_prior(env.unwrapped.system)
    np.testing.assert_array_equal(m1, m2)  # bitwise: same code path and inputs (the seeded draw)
    np.testing.assert_array_equal(c1, c2)
    assert np.all(np.linalg.eigvalsh(c1) > 0)


def test_pd_law_needs_no_model_and_rejects_bad_laws():
    env = gym.make("tldr_gym/Pendulum-v0")
    base = env.unwrapped
    with pytest.raises(ValueError, match="valid laws are"):
        TrackingController(base.system, None, base.tracked_joints, base.torque_limits, law="mpc")
    with pytest.raises(ValueError, match="needs a model"):
        TrackingController(base.system, None, base.tracked_joints, base.torque_limits, law="computed_torque")


def test_gradient_adaptation_that_fits_worse_is_rejected():
    import numpy as np

    from tldr_gym.controllers.adaptation import GradientModel
    from tldr_gym.meta.base import Predictor

    class Constant(Predictor):
        def __init__(self, value):
            self.value = value

        def predict(self, x):
            return np.full((len(x), 1), self.value)

    good, diverged = Constant(1.0), Constant(1e6)
    model = GradientModel(Constant(0.0), lambda x, y: diverged, shots=3)
    for _ in range(3):
        model.observe(np.zeros(4), np.ones(1))
    assert model.predictor.value == 0.0 and model.n_rejected == 1 and model.n_updates == 0
    model = GradientModel(Constant(0.0), lambda x, y: good, shots=3)
    for _ in range(3):
        model.observe(np.zeros(4), np.ones(1))
    assert model.predictor is good and model.n_updates == 1


def test_the_textbook_friction_regressor_is_exact_in_an_env_with_coulomb_friction():
    """The classical answer to friction: the true regressor plus a Coulomb column per joint. The
    env's friction law is in that model class, so it adapts to the oracle's floor (one seeded
    episode: measured 2.3e-5 against the oracle's 2.3e-5 and the plain regressor's 3.8e-2)."""
    from tldr_gym.envs.scenarios import DEFAULT_FRICTION
    from tldr_gym.evaluation.loop import rollout
    from tldr_gym.policies.methods import make_policy

    env = gym.make("tldr_gym/TwoLinkArm-v0", friction=DEFAULT_FRICTION)
    steady = {}
    for method in ("oracle", "regressor", "regressor-friction"):
        ep = rollout(env, make_policy(method, env), seed=2)
        steady[method] = float(np.sqrt(np.mean(np.square(ep["tracking_error"][500:]))))
    assert steady["regressor-friction"] < 2 * steady["oracle"] < 0.01 * steady["regressor"]
