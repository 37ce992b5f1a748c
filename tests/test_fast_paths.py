"""The control loop's fast paths equal the plain computations they replace.

The RLS kernel's innovation inverses against ``np.linalg``; a network's compiled one-point forward
pass against its batch of one; TLDR's features and bias in one pass against separate calls; RLS with the
features shared between the score and the update against the textbook recursion on
``np.linalg.solve``; the controller's kernels against the NumPy law; the batched RLS's
fused call against the per-episode models.
"""

import gymnasium as gym
import numpy as np
import pytest
import torch

from tldr_gym.controllers import LinearPredictor, LinearRLSModel
from tldr_gym.controllers.baselines import classical_controller
from tldr_gym.controllers.rls import innovation_inverse
from tldr_gym.meta.nets import NumpyMLP, init_mlp, mlp_forward
from tldr_gym.meta.tldr import TLDR, TLDRConfig
from tldr_gym.policies.batched import BatchedLinearRLS

pytestmark = [pytest.mark.numeric, pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")]


# -- the RLS kernel's innovation inverses ----------------------------------------------------------
@pytest.mark.parametrize("m", [1, 2, 3, 5])
def test_innovation_inverse_matches_linalg(m):
    rng = np.random.default_rng(m)
    a = rng.normal(size=(40, m, m))
    vpv = a @ np.swapaxes(a, -1, -2)  # V P V^T is symmetric positive semi-definite
    e = rng.normal(size=(40, m))
    s = vpv + 0.99 * np.eye(m)
    for i in range(40):
        s_inv = np.empty((m, m))
        nis = innovation_inverse(vpv[i], e[i], 0.99, s_inv)
        np.testing.assert_allclose(s_inv, np.linalg.inv(s[i]), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(nis, e[i] @ np.linalg.solve(s[i], e[i]), rtol=1e-10)


@pytest.mark.parametrize("m", [1, 2, 3])
def test_singular_innovation_gives_nan_not_an_error(m):
    s_inv = np.empty((m, m))
    nis = innovation_inverse(np.zeros((m, m)), np.ones(m), 0.0, s_inv)  # S = 0
    assert not np.isfinite(s_inv).all() and not np.isfinite(nis)


# -- one-point forward passes --------------------------------------------------------------------
@pytest.mark.parametrize("activation", ["tanh", "relu", "softplus"])
def test_mlp_one_point_equals_its_batch_of_one(activation):
    params = init_mlp([5, 16, 16, 7], torch.Generator().manual_seed(0))
    # biases away from zero, so that every activation's branches are taken
    shift = torch.Generator().manual_seed(1)
    params = {k: v + 0.3 * torch.randn(v.shape, generator=shift, dtype=v.dtype) for k, v in params.items()}
    mean, std = np.linspace(-1, 1, 5), np.linspace(0.5, 2, 5)
    net = NumpyMLP(params, activation, mean, std, output_scale=2.5)
    x = np.random.default_rng(0).normal(size=(50, 5))
    one = np.stack([net(row) for row in x])  # the compiled pass
    assert one.shape == (50, 7)
    np.testing.assert_allclose(one, np.concatenate([net(row[None]) for row in x]), rtol=1e-13, atol=1e-13)
    expected = 2.5 * mlp_forward(params, torch.from_numpy(x), activation, torch.from_numpy(mean), torch.from_numpy(std))
    np.testing.assert_allclose(one, expected.numpy(), rtol=1e-12, atol=1e-12)
    # what is not a number stays so, as in NumPy: no output of a NaN input is finite
    bad = x[0].copy()
    bad[2] = np.nan
    assert np.isnan(net(bad)).all()
    with np.errstate(invalid="ignore"):  # NumPy's softplus (logaddexp) warns of a NaN
        assert np.isnan(net(bad[None])).all()
    # a point of the wrong width is NumPy's error, never a read past the compiled pass's inputs
    with pytest.raises(ValueError, match="broadcast"):
        net(np.zeros(4))
    np.testing.assert_allclose(net(x[0].astype(np.float32)), net(x[:1].astype(np.float32))[0], rtol=1e-12)


@pytest.mark.parametrize("acceleration_inputs", [0, 2])
def test_tldr_columns_are_features_and_bias_in_one_pass(acceleration_inputs):
    config = TLDRConfig(rank=3, hidden=(8,), affine=True, acceleration_inputs=acceleration_inputs, dtype="float64")
    learner = TLDR(8, 2, config)
    x = np.random.default_rng(1).normal(size=(6, 8))
    cols = learner.columns(x)
    assert cols.shape == (6, 2, 4)
    np.testing.assert_array_equal(cols[..., :3], learner.features(x))
    assert learner.bias_feature is not None
    np.testing.assert_array_equal(cols[..., 3], learner.bias_feature(x))
    for i in range(6):  # one point as a vector (the compiled pass): the same columns to round-off
        np.testing.assert_allclose(learner.columns(x[i]), learner.columns(x[i : i + 1])[0], rtol=1e-13, atol=1e-13)


# -- RLS -------------------------------------------------------------------------------------------
def textbook_rls(v, y, w, p, lam):
    """The recursion of :mod:`tldr_gym.controllers.adaptation`'s docstring, on np.linalg.solve."""
    innovation = y - v @ w
    pv = p @ v.T
    s = lam * np.eye(v.shape[0]) + v @ pv
    k = np.linalg.solve(s, pv.T).T
    p = (p - k @ pv.T) / lam
    return w + k @ innovation, 0.5 * (p + p.T), float(innovation @ np.linalg.solve(s, innovation))


def affine_learner():
    return TLDR(8, 2, TLDRConfig(rank=3, hidden=(8,), affine=True, dtype="float64"))


def rls_model(learner, **kwargs):
    return LinearRLSModel(
        learner.features, np.array([0.5, -0.2, 1.0]), np.diag([1.0, 2.0, 0.5]), 4, bias=learner.bias_feature, **kwargs
    )


def transitions(learner, n, seed=0, change_at=None):
    """Inputs and torques of a task ``y = V(x) w* + b(x) + noise`` (``w*`` jumps at ``change_at``)."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 8))
    w = np.array([[0.8, 0.1, 1.3]]).repeat(n, axis=0)
    if change_at is not None:
        w[change_at:] *= 4.0
    y = np.einsum("nmr,nr->nm", learner.features(x), w) + learner.bias_feature(x) + 1e-3 * rng.normal(size=(n, 2))
    return x, y


def test_rls_update_matches_the_textbook_recursion():
    learner = affine_learner()
    model = rls_model(learner, forgetting=0.98, noise_var=1e-4, reset_factor=None, columns=learner.columns)
    x, y = transitions(learner, 60)
    for t in range(60):
        before_w, before_p = model.predictor.weights.copy(), model._p.copy()
        model.observe(x[t], y[t])
        if t >= model.shots:  # past the least-squares fit: one RLS step each
            target = y[t] - learner.bias_feature(x[t])
            w, p, _ = textbook_rls(learner.features(x[t]), target, before_w, before_p, 0.98)
            np.testing.assert_allclose(model.predictor.weights, w, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(model._p, p, rtol=1e-10, atol=1e-12)
    assert model.n_updates == 60 - model.shots + 1


@pytest.mark.parametrize("columns", [True, False])
def test_predict_and_observe_equals_predict_then_observe(columns):
    learner = affine_learner()
    fused = rls_model(learner, columns=learner.columns if columns else None)
    plain = rls_model(learner)
    x, y = transitions(learner, 300, change_at=150)
    for t in range(300):
        expected = plain.predictor.predict(x[t])
        plain.observe(x[t], y[t])
        np.testing.assert_allclose(fused.predict_and_observe(x[t], y[t]), expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(fused.predictor.weights, plain.predictor.weights, rtol=1e-12, atol=1e-12)
    assert fused.n_resets == plain.n_resets >= 1  # the jump reset the covariance, in both
    assert fused.n_updates == plain.n_updates
    # a non-finite transition is predicted (NaN) but not learnt from
    assert not np.isfinite(fused.predict_and_observe(np.full(8, np.nan), y[0])).all()
    assert fused.n_updates == plain.n_updates


def test_assign_weights_takes_the_vector_and_the_setter_still_checks():
    predictor = LinearPredictor(lambda x: np.ones((len(x), 1, 2)), np.zeros(2))
    w = np.array([1.0, 2.0])
    predictor.assign_weights(w)
    assert predictor.weights is w
    np.testing.assert_array_equal(predictor.predict(np.zeros((1, 3))), [[3.0]])
    with pytest.raises(ValueError, match="weights must be finite"):
        predictor.weights = np.array([np.nan, 0.0])


# -- the controller's kernels ----------------------------------------------------------------------
def numpy_law(controller, obs):
    """The computed-torque law in NumPy (what the controller computed before its fast paths)."""
    n = controller.n_dof
    q = np.arctan2(obs[n : 2 * n], obs[:n])
    qd, ref = obs[2 * n : 3 * n], obs[3 * n :].reshape(3, n)
    err = (ref[0] - q + np.pi) % (2 * np.pi) - np.pi
    derr = ref[1] - (0.5 * controller.sample_time) * ref[2] - qd
    v = ref[2] + controller.gains.kd * derr + controller.gains.kp * err
    if controller.model is None:
        tau = controller.pd_kp * err + controller.pd_kd * derr
    else:
        x = np.concatenate([np.sin(q), np.cos(q), qd, v])[None]
        tau = controller.model.predictor.predict(x)[0]
    return np.clip(tau, -controller.limits, controller.limits)


@pytest.mark.parametrize("method", ["oracle", "pd", "regressor"])
def test_controller_kernels_equal_the_numpy_law(method):
    env = gym.make("tldr_gym/TwoLinkArm-v0")
    controller = classical_controller(method, env)
    obs, info = env.reset(seed=3)
    controller.reset(info)
    for _ in range(120):
        expected = numpy_law(controller, obs)
        tau = controller.act_observation(obs)
        np.testing.assert_array_equal(tau, expected)  # bit for bit
        n = controller.n_dof
        q = np.arctan2(obs[n : 2 * n], obs[:n])
        np.testing.assert_array_equal(controller.act(q, obs[2 * n : 3 * n], obs[3 * n :].reshape(3, n)), tau)
        obs, _, _, _, info = env.step(tau)
        controller.observe(info)
    with pytest.raises(ValueError, match="must be finite"):
        controller.act_observation(np.full_like(obs, np.nan))


# -- the batched RLS's fused call -----------------------------------------------------------------
def test_batched_predict_and_observe_equals_the_episodes_alone():
    learner = affine_learner()
    n = 4
    singles = [rls_model(learner, columns=learner.columns) for _ in range(n)]
    batch = BatchedLinearRLS(singles[0], n)
    data = [transitions(learner, 120, seed=i, change_at=60 + 10 * i) for i in range(n)]
    for t in range(120):
        x = np.stack([d[0][t] for d in data])
        y = np.stack([d[1][t] for d in data])
        mask = np.ones(n, dtype=bool)
        if t % 7 == 3:
            mask[1] = False  # not fed this step (as a diverged step)
        if t % 11 == 5:
            x[2, 0] = np.nan  # not finite: predicted NaN, not learnt from
        pred = batch.predict_and_observe(x, y, mask, {})
        for i, single in enumerate(singles):
            if not mask[i]:
                assert np.isnan(pred[i]).all()
                continue
            np.testing.assert_allclose(pred[i], single.predict_and_observe(x[i], y[i]), rtol=1e-10, atol=1e-12)
    for i, single in enumerate(singles):
        np.testing.assert_allclose(batch.weights[i], single.predictor.weights, rtol=1e-9, atol=1e-12)
        assert batch.n_updates[i] == single.n_updates and batch.n_resets[i] == single.n_resets
    assert batch.n_resets.sum() >= 1
