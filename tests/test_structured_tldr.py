"""TLDR's rigid-body structure (``velocity_inputs``, ``structure="rigid_body"``, the "tldr-rb" learner):
columns exactly affine in q'' and quadratic in q', torch and NumPy agree, checkpoints, rank
truncation and the joint-count check.

The networks are float64 of width 8 (except the float32 closed-form-head test): NumPy vs torch and one
point vs a batch differ by reordered sums, ~1e-15 of the columns' size, so they are compared to 1e-12 of
it; checkpoints round-trip bitwise (same parameters, same code path).
"""

import numpy as np
import pytest
import torch

from tldr_gym.meta import load, make_learner
from tldr_gym.meta.base import TaskData
from tldr_gym.meta.registry import get_learner, learner_preset
from tldr_gym.meta.tldr import TLDR, TLDRConfig

TINY = {"hidden": (8, 8), "steps": 20, "dtype": "float64"}


def inputs(rng, n_points, n_joints):
    q = rng.uniform(-np.pi, np.pi, size=(n_points, n_joints))
    v = 3 * rng.standard_normal((n_points, n_joints))
    a = 10 * rng.standard_normal((n_points, n_joints))
    return np.concatenate([np.sin(q), np.cos(q), v, a], axis=1)


def tasks(rng, n_joints, n_outputs, n_tasks=3, n_points=40):
    return [
        TaskData(inputs(rng, n_points, n_joints), rng.standard_normal((n_points, n_outputs))) for _ in range(n_tasks)
    ]


@pytest.fixture(scope="module")
def arm_model():
    rng = np.random.default_rng(0)
    learner = make_learner("tldr-rb", 8, 2, 4, **TINY)
    learner.meta_train(tasks(rng, 2, 2))
    return learner


def test_rigid_body_resolves_the_structure_and_the_network_sees_only_sin_cos(arm_model):
    cfg = arm_model.config
    assert cfg.structure == "rigid_body" and cfg.acceleration_inputs == 2 and cfg.velocity_inputs == 2
    assert arm_model.joints == 2 and arm_model.net.net_inputs == 4
    # G_0, 2 acceleration blocks, 2 velocity blocks, 3 products v_j v_k (j <= k)
    assert arm_model.net.blocks == 8
    assert arm_model.net.layer_sizes(4) == [4, 8, 8, 8 * 2 * 4]


def test_columns_are_affine_in_accelerations_and_quadratic_in_velocities(arm_model):
    rng = np.random.default_rng(1)
    x = inputs(rng, 5, 2)
    scale = np.abs(arm_model.columns(x)).max()  # differences of columns ~scale vanish to ~1e-15 * scale

    def along(i, h):
        e = np.zeros(8)
        e[i] = 1.0
        return arm_model.columns(x + h * e)

    for j in range(2):
        a = 6 + j  # acceleration j: the second difference vanishes (affine)
        assert np.abs(along(a, 2.0) - 2 * along(a, 1.0) + along(a, 0.0)).max() < 1e-12 * scale
        v = 4 + j  # velocity j: the third difference vanishes, the second does not (quadratic)
        third = along(v, 3.0) - 3 * along(v, 2.0) + 3 * along(v, 1.0) - along(v, 0.0)
        assert np.abs(third).max() < 1e-12 * scale
        assert np.abs(along(v, 2.0) - 2 * along(v, 1.0) + along(v, 0.0)).max() > 1e-6 * scale
    # no product of a velocity and an acceleration; the product of the two velocities is there
    ea, ev, ew = np.eye(8)[6], np.eye(8)[4], np.eye(8)[5]
    cols = arm_model.columns

    def cross(e1, e2):
        return cols(x + e1 + e2) - cols(x + e1) - cols(x + e2) + cols(x)

    assert np.abs(cross(ea, ev)).max() < 1e-12 * scale
    assert np.abs(cross(ev, ew)).max() > 1e-6 * scale


@pytest.mark.numeric  # NumPy vs torch kernels
def test_torch_and_numpy_columns_agree(arm_model):
    rng = np.random.default_rng(2)
    x = inputs(rng, 7, 2)
    np_cols = arm_model.columns(x)
    torch_cols = arm_model.net.torch_columns(torch.from_numpy(x)).numpy()
    assert np.abs(np_cols - torch_cols).max() < 1e-12 * np.abs(np_cols).max()
    # one point as a vector, and the features-major layout of training
    # another kernel path: 1e-12 of the columns' size as above, not per element (rtol=1e-13, atol=0 would
    # fail on an element near 0 under a reordered sum)
    assert np.abs(arm_model.columns(x[3]) - np_cols[3]).max() < 1e-12 * np.abs(np_cols).max()
    net = arm_model.net
    xt = ((torch.from_numpy(x) - net.input_mean) / net.input_std).T
    cols_t = net.columns_t(xt).reshape(2, net.n_columns(), 7).permute(2, 0, 1).numpy() * net.output_scale
    assert np.abs(cols_t - np_cols).max() < 1e-12 * np.abs(np_cols).max()


def test_velocity_structure_recovers_a_quadratic_law_exactly():
    """Data that are exactly y = w1 v^2 sin q + w2 a: the structured model fits them to round-off
    far outside the training velocities (it cannot be wrong in v)."""
    rng = np.random.default_rng(3)
    data = []
    for _ in range(4):
        w = rng.uniform(0.5, 2.0, size=2)
        x = inputs(rng, 60, 1)
        y = w[0] * x[:, 2] ** 2 * x[:, 0] + w[1] * x[:, 3]
        data.append(TaskData(x, y[:, None]))
    learner = make_learner("tldr-rb", 4, 1, 2, hidden=(16, 16), steps=300, lbfgs_steps=300, dtype="float64")
    learner.meta_train(data)
    x = inputs(rng, 50, 1)
    x[:, 2] *= 5  # velocities 5x wider than in training
    y = 1.3 * x[:, 2] ** 2 * x[:, 0] + 0.7 * x[:, 3]
    pred = learner.adapt(x[:20], y[:20, None]).predict(x)[:, 0]
    assert np.sqrt(np.mean((pred - y) ** 2) / np.mean(y**2)) < 1e-3


def test_save_load_roundtrip_is_exact(arm_model, tmp_path):
    arm_model.save(tmp_path / "ck", metadata={"env_id": "tldr_gym/TwoLinkArm-v0"})
    back = load(tmp_path / "ck", method="tldr-rb", env_id="tldr_gym/TwoLinkArm-v0")
    assert type(back).__name__ == "TLDRRB" and back.config == arm_model.config
    x = inputs(np.random.default_rng(4), 6, 2)
    assert np.array_equal(back.columns(x), arm_model.columns(x))
    assert np.array_equal(back.train_weights, arm_model.train_weights)


def test_a_checkpoint_without_the_new_fields_loads_bit_identically(tmp_path):
    rng = np.random.default_rng(5)
    learner = make_learner("tldr", 8, 2, 3, acceleration_inputs=2, **TINY)
    learner.meta_train(tasks(rng, 2, 2))
    path = learner.save(tmp_path / "old")
    import json

    header = json.loads((path / "config.json").read_text())
    for k in ("velocity_inputs", "structure"):
        del header["config"][k]
    (path / "config.json").write_text(json.dumps(header))
    from tldr_gym.meta.checkpoints import rehash

    rehash(path)  # the seal covers the config: an old checkpoint you trust is re-sealed once
    back = load(path)
    assert back.config == learner.config and back.config.velocity_inputs == 0
    x = inputs(rng, 5, 2)
    assert np.array_equal(back.columns(x), learner.columns(x))


@pytest.mark.numeric  # SVD and einsum in torch
def test_truncate_rank_keeps_the_structured_predictions():
    rng = np.random.default_rng(6)
    learner = make_learner("tldr-rb", 8, 2, 6, **TINY)
    learner.meta_train(tasks(rng, 2, 2, n_tasks=5))
    net = learner.net
    X = torch.from_numpy(inputs(rng, 30, 2))[None].repeat(5, 1, 1)
    M = torch.ones(5, 30, dtype=torch.float64)
    W = torch.from_numpy(rng.standard_normal((5, 3)) @ rng.standard_normal((3, 6)))
    before = torch.einsum("tnmr,tr->tnm", net.torch_columns(X), W)
    W_new, singular = net.truncate_rank(W, X, M, rank_tol=1e-8)
    assert net.rank == 3 and W_new.shape == (5, 3) and len(singular) == 5  # min(T, r)
    after = torch.einsum("tnmr,tr->tnm", net.torch_columns(X), W_new)
    # W has exact rank 3: the dropped singular values are float64 round-off (~1e-15 relative), 1e-9 is wide
    assert torch.allclose(after, before, rtol=1e-9, atol=1e-9 * float(before.abs().max()))
    x = X[0].numpy()
    assert np.allclose(net.numpy_columns(x), net.torch_columns(X[0]).numpy(), rtol=1e-12, atol=1e-12)


def test_auto_rank_trains_with_the_structure():
    learner = make_learner("tldr-rb", 4, 1, "auto", max_rank=4, auto_finetune_steps=5, **TINY)
    learner.meta_train(tasks(np.random.default_rng(7), 1, 1))
    assert 1 <= learner.rank <= 4 and learner.features(np.zeros(4) + 0.5).shape == (1, learner.rank)


def test_a_model_refuses_another_joint_count_naming_both(arm_model):
    pendulum_x = inputs(np.random.default_rng(8), 3, 1)
    match = r"built for 2 joint\(s\).*8 columns.*4 columns \(1 joint\(s\)\)"
    with pytest.raises(ValueError, match=match):
        arm_model.columns(pendulum_x)
    with pytest.raises(ValueError, match=match):
        arm_model.columns(pendulum_x[0])
    with pytest.raises(ValueError, match=match):
        arm_model.features(pendulum_x)
    with pytest.raises(ValueError, match=match):
        arm_model.adapt(pendulum_x, np.zeros((3, 2)))
    with pytest.raises(ValueError, match=match):
        make_learner("tldr-rb", 8, 2, 3, **TINY).meta_train(tasks(np.random.default_rng(9), 1, 2))


def test_the_pretrained_arm_model_refuses_the_pendulum_env():
    import gymnasium as gym

    from tldr_gym import pretrained
    from tldr_gym.policies.methods import make_policy

    if ("tldr_gym/TwoLinkArm-v0", "tldr-rb") not in pretrained.available():
        pytest.skip("no shipped tldr-rb checkpoint")
    path = pretrained.path("TwoLinkArm-v0", "tldr-rb")
    with pytest.raises(ValueError, match="TwoLinkArm-v0.*Pendulum-v0"):
        load(path, method="tldr-rb", env_id="tldr_gym/Pendulum-v0")
    with pytest.raises(ValueError, match="TwoLinkArm-v0.*Pendulum-v0"):
        make_policy("tldr-rb", gym.make("tldr_gym/Pendulum-v0"), checkpoint=path)
    learner = load(path)  # unchecked load: the model itself still refuses 1-joint inputs
    with pytest.raises(ValueError, match=r"built for 2 joint\(s\).*\(1 joint\(s\)\)"):
        learner.columns(np.zeros(4))


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("velocity_inputs", -1, r"velocity_inputs = -1 is invalid; valid range is integers >= 0"),
        ("velocity_inputs", 1.5, r"velocity_inputs = 1.5 is invalid; valid range is integers >= 0"),
        ("structure", "lagrangian", r"unknown structure 'lagrangian'; valid structures are generic, rigid_body"),
    ],
)
def test_bad_config_values_name_the_value_and_the_valid_range(field, value, match):
    with pytest.raises(ValueError, match=match):
        TLDRConfig(**{field: value})


def test_bad_structure_for_the_inputs_is_refused():
    with pytest.raises(ValueError, match=r"4n columns; got input_dim = 6"):
        make_learner("tldr-rb", 6, 1, 2, **TINY)
    with pytest.raises(ValueError, match=r"2 joint\(s\) \(8 inputs\) needs acceleration_inputs = 2 \(or 0"):
        TLDR(8, 2, TLDRConfig(structure="rigid_body", acceleration_inputs=1))
    with pytest.raises(ValueError, match=r"velocity_inputs = 6 is invalid for 8 inputs .*valid range is \[0, 5\]"):
        TLDR(8, 2, TLDRConfig(acceleration_inputs=2, velocity_inputs=6))
    with pytest.raises(ValueError, match="forces structure = 'rigid_body'"):
        make_learner("tldr-rb", 8, 2, 3, structure="generic")


def test_generic_velocity_structure_without_rigid_body():
    """velocity_inputs on its own (any layout): quadratic in those inputs, the rest free."""
    rng = np.random.default_rng(10)
    x = rng.standard_normal((20, 5))
    learner = make_learner("tldr", 5, 1, 2, velocity_inputs=2, acceleration_inputs=1, **TINY)
    learner.meta_train([TaskData(x, rng.standard_normal((20, 1)))])
    assert learner.net.blocks == 1 + 1 + 2 + 3 and learner.net.net_inputs == 2
    assert learner.joints is None  # no joint-count check without the rigid-body layout
    # float64 NumPy vs torch: reordered sums ~1e-15, rtol 1e-12 with np.allclose's atol 1e-8
    assert np.allclose(learner.columns(x), learner.net.torch_columns(torch.from_numpy(x)).numpy(), rtol=1e-12)


def test_tldr_rb_is_registered_with_presets_for_every_env():
    spec = get_learner("tldr-rb")
    assert spec.learner_cls.name == "tldr-rb" and spec.config_defaults == {"structure": "rigid_body"}
    for env_id, rank in (("tldr_gym/Pendulum-v0", 6), ("tldr_gym/TwoLinkArm-v0", 14), ("tldr_gym/Acrobot-v0", 14)):
        assert learner_preset("tldr-rb", env_id)[0] == rank


def arm_like_tasks(rng, n_tasks=6, n_points=60):
    """Two-joint tasks whose torques are exactly rigid-body shaped: a rank-3 mix of
    cos q2 (2 a1 + a2) - sin q2 v2^2, sin q1 and a2 + v1 v2 cos q1."""
    out = []
    for _ in range(n_tasks):
        x = inputs(rng, n_points, 2)
        s, c, v, a = x[:, :2], x[:, 2:4], x[:, 4:6], x[:, 6:]
        cols = np.stack(
            [
                np.stack([c[:, 1] * (2 * a[:, 0] + a[:, 1]) - s[:, 1] * v[:, 1] ** 2, c[:, 1] * a[:, 0]], -1),
                np.stack([s[:, 0], 0 * s[:, 0]], -1),
                np.stack([a[:, 1] + v[:, 0] * v[:, 1] * c[:, 0], a[:, 1]], -1),
            ],
            -1,
        )
        out.append(TaskData(x, cols @ rng.uniform(0.5, 2.0, size=3)))
    return out


def test_the_closed_form_head_fits_the_last_layer_far_better_than_adam_alone():
    rng = np.random.default_rng(11)
    data = arm_like_tasks(rng, 6, 300)
    cfg = {"hidden": (16, 16), "steps": 200, "dtype": "float64"}
    plain = make_learner("tldr-rb", 8, 2, 3, **cfg).meta_train(data)
    closed = make_learner("tldr-rb", 8, 2, 3, closed_form_head=True, **cfg).meta_train(data)
    # the same hidden layers (the head is fitted after the last optimiser step), a far better fit
    for name, p in plain.params.items():
        if not name.startswith(f"layer{plain.net.last_layer()}"):
            assert torch.equal(p, closed.params[name])
    assert closed.history[-1]["step"] == 200
    assert closed.history[-1]["relative_mse"] < 1e-2 * plain.history[-1]["relative_mse"]
    # the recorded weights are the least-squares ones on the new features and the noise is its residual
    assert closed.train_weights.shape == (6, 3) and closed.noise_var < 1e-2 * plain.noise_var
    held_out = arm_like_tasks(np.random.default_rng(12), 1)[0]

    def error(learner):
        pred = learner.adapt(held_out.x[:10], held_out.y[:10]).predict(held_out.x)
        return np.sqrt(np.mean((pred - held_out.y) ** 2) / np.mean(held_out.y**2))

    assert error(closed) < 0.5 * error(plain)


@pytest.mark.numeric  # float32 torch vs float64 NumPy
def test_the_closed_form_head_keeps_torch_and_numpy_in_step_and_round_trips(tmp_path):
    rng = np.random.default_rng(13)
    learner = make_learner(
        "tldr-rb", 8, 2, 4, hidden=(8, 8), steps=20, lbfgs_steps=20, refine="projected", closed_form_head=True
    )
    learner.meta_train(arm_like_tasks(rng, 4, 30))
    x = inputs(rng, 7, 2)
    np.testing.assert_allclose(
        learner.columns(x),
        learner.net.torch_columns(torch.from_numpy(x).float()).double().numpy(),
        rtol=1e-4,  # the float32 torch pass vs float64 NumPy on the same weights: float32 round-off ~1e-6
        atol=1e-5,
    )
    back = load(learner.save(tmp_path / "ck"), method="tldr-rb")
    assert back.config.closed_form_head and np.array_equal(back.columns(x), learner.columns(x))


def test_the_closed_form_head_works_on_the_generic_network_and_refuses_affine():
    rng = np.random.default_rng(14)
    data = [
        TaskData(x := rng.uniform(-1, 1, (50, 2)), np.stack([x[:, 0] ** 2, np.sin(x[:, 1])], -1) @ rng.uniform(1, 2, 2))
        for _ in range(5)
    ]
    learner = make_learner("tldr", 2, 1, 2, hidden=(16, 16), steps=100, dtype="float64", closed_form_head=True)
    plain = make_learner("tldr", 2, 1, 2, hidden=(16, 16), steps=100, dtype="float64").meta_train(data)
    learner.meta_train(data)
    assert learner.history[-1]["relative_mse"] < 0.1 * plain.history[-1]["relative_mse"]
    with pytest.raises(ValueError, match="closed_form_head needs affine = False"):
        TLDRConfig(closed_form_head=True, affine=True)
    with pytest.raises(ValueError, match="head_sweeps"):
        TLDRConfig(head_sweeps=-1)
