"""Adaptation returns a finite model no worse on its support set than the prior, or falls back
(with a RuntimeWarning, counted on the predictor); the shared y = V(x) w predictor."""

import warnings

import numpy as np
import pytest

from tldr_gym.meta import LinearPredictor, learner_names, make_learner
from tldr_gym.meta.tasks import grid_tasks

# tldr-rb reads a chain's (sin q, cos q, q', q''), not these toy inputs: tests/test_structured_tldr.py
GENERIC = tuple(m for m in learner_names() if m != "tldr-rb")
TINY = {
    "tldr": {"steps": 200},
    "maml": {"steps": 20, "inner_steps": 2, "adapt_steps": 10},
    "anil": {"steps": 20, "inner_steps": 2, "adapt_steps": 10},
    "coda": {"steps": 100, "adapt_steps": 20},
}


def support_mse(predictor, x, y):
    return float(np.mean((predictor.predict(x) - y) ** 2))


@pytest.fixture(scope="module")
def pendulum():
    return grid_tasks("pendulum", "train", n_points=300), grid_tasks(
        "pendulum", "test", n_tasks=3, n_points=300, seed=1
    )


@pytest.fixture(scope="module")
def trained(pendulum):
    train, _ = pendulum
    return {m: make_learner(m, 4, 1, 3, **TINY[m]).meta_train(train) for m in GENERIC}


@pytest.mark.parametrize("method", ["maml", "anil"])
@pytest.mark.parametrize("shots", [3, 200])
def test_diverging_inner_steps_keep_the_best_finite_parameters(pendulum, method, shots):
    """The reported failure: MAML adapted on pendulum data gave relative MSE 1e39 (K = 3) and
    1e27 (K = 200). An inner_lr of 10 reproduces the divergence."""
    train, test = pendulum
    learner = make_learner(method, 4, 1, None, steps=10, inner_lr=10.0, adapt_steps=50).meta_train(train)
    task = test[0]
    x, y = task.x[:shots], task.y[:shots]
    with pytest.warns(RuntimeWarning, match=f"{method} adaptation: .*(diverged|non-finite|not finite)"):
        pred = learner.adapt(x, y)
    assert pred.fell_back and np.isfinite(pred.support_loss)
    full = pred.predict(task.x)
    assert np.all(np.isfinite(full))
    assert support_mse(pred, x, y) <= support_mse(learner.prior(), x, y)
    assert pred.support_loss <= support_mse(learner.prior(), x, y) / learner.output_scale**2 * (1 + 1e-6)


@pytest.mark.parametrize("method", GENERIC)
def test_adaptation_is_finite_and_no_worse_than_the_prior_on_its_support(trained, pendulum, method):
    learner = trained[method]
    rng = np.random.default_rng(0)
    for task in pendulum[1]:
        for shots in (1, 3, 10, 50):
            idx = rng.choice(task.x.shape[0], shots, replace=False)
            x, y = task.x[idx], task.y[idx]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                pred = learner.adapt(x, y)
            assert np.all(np.isfinite(pred.predict(task.x)))
            prior = support_mse(learner.prior(), x, y)
            assert support_mse(pred, x, y) <= prior * (1 + 1e-9) + 1e-12, (shots, prior)
            assert isinstance(pred.fell_back, bool) and np.isfinite(pred.support_loss)


@pytest.mark.parametrize("method", GENERIC)
def test_a_good_adaptation_does_not_fall_back(trained, pendulum, method):
    learner = trained[method]
    task = pendulum[1][0]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        pred = learner.adapt(task.x[:50], task.y[:50])
    assert pred.fell_back is False
    assert support_mse(pred, task.x[:50], task.y[:50]) < support_mse(learner.prior(), task.x[:50], task.y[:50])


@pytest.mark.parametrize("method", ["coda", "maml", "anil"])
@pytest.mark.parametrize("scaled", ["x", "y", "both"])
def test_huge_inputs_or_targets_give_finite_predictions(trained, pendulum, method, scaled):
    learner = trained[method]
    task = pendulum[1][0]
    x = task.x[:10] * (1e150 if scaled in ("x", "both") else 1.0)
    y = task.y[:10] * (1e150 if scaled in ("y", "both") else 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        pred = learner.adapt(x, y)
    assert np.all(np.isfinite(pred.predict(x))) and np.all(np.isfinite(pred.predict(task.x)))
    if scaled != "x":
        assert pred.fell_back


def test_coda_non_finite_loss_returns_the_prior_with_a_warning(trained, pendulum):
    learner = trained["coda"]
    task = pendulum[1][0]
    with pytest.warns(RuntimeWarning, match="returning the prior"):
        pred = learner.adapt(task.x[:10], task.y[:10] * 1e150)
    assert pred.fell_back and not np.isfinite(pred.support_loss)
    np.testing.assert_array_equal(pred.predict(task.x), learner.prior().predict(task.x))  # bitwise: the prior itself


@pytest.mark.parametrize("scale", [1e150, 1e300])
def test_tldr_closed_form_stays_finite_or_says_the_scale_is_out_of_range(trained, pendulum, scale):
    learner = trained["tldr"]
    task = pendulum[1][0]
    try:
        pred = learner.adapt(task.x[:10], task.y[:10] * scale)
    except ValueError as exc:
        assert "out of range" in str(exc)
    else:
        assert np.all(np.isfinite(pred.predict(task.x))) and not pred.fell_back
    pred = learner.adapt(task.x[:10] * 1e150, task.y[:10])
    assert np.all(np.isfinite(pred.predict(task.x)))


def test_tldr_support_loss_is_the_relative_support_mse(trained, pendulum):
    learner = trained["tldr"]
    task = pendulum[1][1]
    pred = learner.adapt(task.x[:20], task.y[:20])
    # float64 both (adaptation is NumPy): the residuals V w - y recomputed through the predictor, cancellation
    # ~eps |y| / |residual| ~1e-14 relative; pytest.approx's 1e-6 is wide
    assert pred.support_loss == pytest.approx(support_mse(pred, task.x[:20], task.y[:20]) / learner.output_scale**2)
    assert learner.prior().support_loss is None and learner.prior().fell_back is False


# -- the shared predictor ------------------------------------------------------------------------
def features(x):
    x = np.asarray(x)
    return np.stack([np.sin(x[:, :1]), x[:, 1:2] ** 2], axis=-1)  # (N, 1, 2)


def test_linear_predictor_as_the_controllers_build_it():
    x = np.array([[0.3, -1.0], [1.2, 0.5]])
    p = LinearPredictor(features, [2.0, -1.0])  # below: V w vs the same 2-term sum, a few ulps (rtol 1e-7)
    np.testing.assert_allclose(p.predict(x)[:, 0], 2 * np.sin(x[:, 0]) - x[:, 1] ** 2)
    assert p.predict(x[0]).shape == (1,) and p.features(x[0]).shape == (1, 2)
    p.weights = np.array([1.0, 0.0])  # an online estimator assigns the weights
    np.testing.assert_allclose(p.predict(x)[:, 0], np.sin(x[:, 0]))
    with pytest.raises(ValueError, match="weights must be finite"):
        p.weights = [np.nan, 1.0]
    with pytest.raises(ValueError, match="weights must be finite"):
        LinearPredictor(features, [np.inf, 1.0])
    with pytest.raises(ValueError, match="covariance"):
        p.predict_with_std(x)
    with pytest.raises(ValueError, match=r"features must have shape \(N, m, 3\)"):
        LinearPredictor(features, [1.0, 2.0, 3.0]).predict(x)
    biased = LinearPredictor(features, [1.0, 0.0], bias=lambda x: np.ones((x.shape[0], 1)))
    np.testing.assert_allclose(biased.predict(x)[:, 0], np.sin(x[:, 0]) + 1)


def test_linear_predictor_with_covariance_and_checked_inputs():
    p = LinearPredictor(features, [1.0, 2.0], covariance=np.eye(2), noise_var=0.5, input_dim=2)
    mean, std = p.predict_with_std(np.array([0.0, 0.0]))
    assert mean.shape == std.shape == (1,) and std[0] == pytest.approx(np.sqrt(0.5))
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        p.predict(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN or inf"):
        p.predict(np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match="covariance must be a finite"):
        LinearPredictor(features, [1.0, 2.0], covariance=np.eye(3))


def test_tldr_affine_bias_feature_is_declared(pendulum):
    learner = make_learner("tldr", 4, 1, 3, steps=20, affine=True).meta_train(pendulum[0])
    x = pendulum[1][0].x[:5]
    assert callable(learner.bias_feature) and learner.bias_feature(x).shape == (5, 1)
    prior = learner.prior()
    # the predictor's product and the test's, maybe other kernels: float64 sums of 3 terms, ulps (rtol 1e-7)
    np.testing.assert_allclose(prior.predict(x), learner.features(x) @ prior.weights + learner.bias_feature(x))
