"""The closed-form systems against themselves, against an independent implementation, and on bad input."""

import ast
import pathlib

import numpy as np
import pytest

from tldr_gym.physics import (
    SPLITS,
    Dipole,
    DipoleParams,
    Pendulum,
    PendulumParams,
    TwoLinkParams,
    acrobot,
    arm,
    make_system,
)
from tldr_gym.physics.parameters import ParamRange

DYNAMICAL = {"pendulum": Pendulum(), "arm": arm(), "acrobot-both": acrobot(rows="both")}


def random_states(rng, n_dof, n=64):
    return rng.uniform(-np.pi, np.pi, (n, n_dof)), rng.normal(0, 2, (n, n_dof)), rng.normal(0, 5, (n, n_dof))


def test_physics_imports_no_simulator_or_learning_library():
    root = pathlib.Path(__file__).parents[1] / "tldr_gym" / "physics"
    for path in root.glob("*.py"):
        tree = ast.parse(path.read_text())
        names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        names |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        assert not {m.split(".")[0] for m in names} & {"mujoco", "gymnasium", "torch"}, path


@pytest.mark.parametrize("name", list(DYNAMICAL))
def test_features_times_weights_is_inverse_dynamics(name):
    system = DYNAMICAL[name]
    rng = np.random.default_rng(0)
    params = system.distribution.sample(rng, "ood")
    q, qd, qdd = random_states(rng, system.n_dof)
    tau = system.inverse_dynamics(params, q, qd, qdd)
    x = system.inputs(q, qd, qdd)
    # regressor vs direct M qdd + h, float64 sums of <= 7 terms ~15 on torques ~20: round-off ~1e-14
    # (measured 7e-15), 1e-12 holds on any CPU; forward_dynamics solves M (cond <= ~15): measured 6e-15
    np.testing.assert_allclose(system.features(x) @ system.weights(params), tau, atol=1e-12)
    np.testing.assert_allclose(system.forward_dynamics(params, q, qd, tau), qdd, atol=1e-10)


def test_acrobot_elbow_row_is_the_second_row_of_the_arm():
    rng = np.random.default_rng(1)
    params = arm().distribution.sample(rng)
    x = arm().inputs(*random_states(rng, 2))
    full = arm().targets(params, x)
    for damping, rank in ((True, 4), (False, 3)):
        elbow = acrobot(damping=damping, rows="elbow")
        assert elbow.rank == rank and elbow.n_outputs == 1
        expected = arm(damping=damping).targets(params, x)[:, 1]
        # the elbow row's own features vs the arm's second row: float64 sums of a few terms ~10, 1e-12 holds
        np.testing.assert_allclose(elbow.targets(params, x)[:, 0], expected, atol=1e-12)
    assert np.abs(full).max() > 1  # a non-trivial check


def test_mass_matrix_is_symmetric_positive_definite():
    rng = np.random.default_rng(2)
    system = arm()
    for split in SPLITS:
        params = system.distribution.sample(rng, split)
        M = system.mass_matrix(params, rng.uniform(-np.pi, np.pi, (100, 2)))
        np.testing.assert_allclose(M, np.swapaxes(M, -1, -2))  # off-diagonals from one expression: rtol 1e-7 wide
        assert np.all(np.linalg.eigvalsh(M) > 0)


def test_gymnasium_acrobot_book_equations_match():
    """Gymnasium's Acrobot-v1 `_dsdt` (book variant) is an implementation nobody here wrote."""
    from gymnasium.envs.classic_control.acrobot import AcrobotEnv

    gym_acrobot = AcrobotEnv()
    assert gym_acrobot.book_or_nips == "book"
    rng = np.random.default_rng(3)
    system = acrobot(damping=False, gravity=9.8, rows="both")
    for _ in range(20):
        m1, m2, l1, lc1, lc2, inertia = rng.uniform([0.5, 0.5, 0.6, 0.2, 0.2, 0.05], [1.5, 1.5, 1.5, 0.6, 0.6, 1.0])
        gym_acrobot.LINK_MASS_1, gym_acrobot.LINK_MASS_2 = m1, m2
        gym_acrobot.LINK_LENGTH_1, gym_acrobot.LINK_COM_POS_1, gym_acrobot.LINK_COM_POS_2 = l1, lc1, lc2
        gym_acrobot.LINK_MOI = inertia
        params = TwoLinkParams(m1, m2, l1, 1.0, lc1, lc2, inertia, inertia, 0.0, 0.0)
        q, qd = rng.uniform(-np.pi, np.pi, 2), rng.normal(0, 2, 2)
        torque = rng.uniform(-2, 2)
        *_, dd1, dd2, _ = gym_acrobot._dsdt(np.array([*q, *qd, torque]))
        ours = system.forward_dynamics(params, q, qd, np.array([0.0, torque]))
        # our solve vs Gymnasium's book equations, both float64 on accelerations ~10: round-off ~1e-14
        np.testing.assert_allclose(ours, [dd1, dd2], rtol=1e-10, atol=1e-10)


def test_pendulum_weights_are_physical():
    p = PendulumParams(mass=2.0, length=1.0, com=0.5, inertia=0.1, damping=0.3)
    # the same products in float64, possibly in another order: a few ulps, rtol 1e-7 is wide
    np.testing.assert_allclose(Pendulum().weights(p), [0.1 + 2 * 0.25, 2 * 9.81 * 0.5, 0.3])
    assert Pendulum(damping=False).rank == 2


def test_dipole_field_is_minus_gradient_of_potential():
    system, params = Dipole(), DipoleParams(U=1.5, p=0.25)
    x = Dipole.test_grid()
    h = 1e-6
    grad = np.stack(
        [(system.potential(params, x + h * e) - system.potential(params, x - h * e)) / (2 * h) for e in np.eye(2)],
        axis=-1,
    )
    # central differences, h = 1e-6: truncation ~h^2 and cancellation ~eps/h = 2e-10, so 1e-6 holds
    np.testing.assert_allclose(system.field(params, x), -grad, rtol=1e-6, atol=1e-6)


def test_dipole_authors_setup():
    assert len(Dipole.train_tasks()) == 9 and len(Dipole.test_tasks()) == 4
    train, test = Dipole.train_grid(), Dipole.test_grid()
    assert train.shape == (400, 2) and test.shape == (400, 2)
    # bitwise: the grid ends are the given bounds; 1.1 a linspace end, to round-off
    assert train[:, 0].min() == -1 and train[:, 1].min() == 0.1 and test[:, 0].max() == pytest.approx(1.1)


@pytest.mark.parametrize("name", ["pendulum", "arm", "acrobot", "dipole"])
def test_splits_sample_their_ranges(name):
    dist = make_system(name).distribution
    rng = np.random.default_rng(4)
    for _ in range(50):
        train, ood = dist.sample(rng, "train"), dist.sample(rng, "ood")
        for field, r in dist.ranges.items():
            assert r.low <= getattr(train, field) <= r.high
            value = getattr(ood, field)
            assert r.ood_low <= value <= r.ood_high and not (r.low < value < r.high)


def test_same_seed_same_parameters():
    dist = arm().distribution
    a = [dist.sample(np.random.default_rng(7), s) for s in SPLITS]
    b = [dist.sample(np.random.default_rng(7), s) for s in SPLITS]
    assert a == b


@pytest.mark.parametrize(
    "values, match",
    [
        ({"mass": -1.0}, r"'mass' = -1.0 is invalid; valid range is \(0, inf\)"),
        ({"length": 0.0}, r"'length' = 0.0 is invalid"),
        ({"com": 2.0}, r"'com' = 2.0 is invalid.*\(0, length=1.0\]"),
        ({"damping": -0.1}, r"'damping' = -0.1 is invalid; valid range is \[0, inf\)"),
        ({"inertia": float("nan")}, r"'inertia' = nan is invalid"),
        ({"colour": 1.0}, r"unknown parameter name\(s\) \['colour'\].*valid names"),
    ],
)
def test_invalid_parameters_name_the_parameter_and_range(values, match):
    base = PendulumParams(mass=1.0, length=1.0, com=0.5, inertia=0.1, damping=0.1)
    with pytest.raises(ValueError, match=match):
        PendulumParams.from_mapping(values, base=base)


def test_unknown_system_and_split_list_valid_names():
    with pytest.raises(ValueError, match="valid systems are dipole, pendulum, acrobot, arm"):
        make_system("cartpole")
    with pytest.raises(ValueError, match="valid splits are train, test, ood"):
        arm().distribution.sample(np.random.default_rng(0), "validation")


def test_wrong_input_shape_names_the_shape():
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 8\), got \(5, 4\)"):
        arm().features(np.zeros((5, 4)))
    with pytest.raises(ValueError, match="qdd must have shape"):
        arm().inputs(np.zeros(2), np.zeros(2), np.zeros(3))


def test_ood_ranges_must_enclose_training_range():
    with pytest.raises(ValueError):
        ParamRange(1.0, 2.0, 1.5, 3.0)


@pytest.mark.parametrize(
    "cls, values, named, quantity",
    [
        (TwoLinkParams, {"length1": 1e300}, "'length1' = 1e\\+300", "th1"),
        (TwoLinkParams, {"mass2": 1e160, "length1": 1e160}, "'mass2' = 1e\\+160, 'length1' = 1e\\+160", "th1"),
        (
            TwoLinkParams,
            {"inertia1": 1.7e308, "mass1": 1e308, "com1": 1.0, "length1": 1.0},
            "'inertia1' = 1.7e\\+308, 'mass1' = 1e\\+308",
            "th1",
        ),
        (
            PendulumParams,
            {"mass": 1e300, "com": 1e300, "length": 1e300},
            "'mass' = 1e\\+300, 'com' = 1e\\+300",
            "the inertia about the pivot",
        ),
    ],
)
def test_parameters_whose_derived_quantities_overflow_are_out_of_range(cls, values, named, quantity):
    base = cls.from_mapping({}, base=(arm() if cls is TwoLinkParams else Pendulum()).distribution.mean())
    with pytest.raises(ValueError, match=f"parameter\\(s\\) {named} out of range: {quantity} = .* overflows"):
        cls.from_mapping(values, base=base)


def test_extreme_but_finite_physics_is_accepted():
    base = arm().distribution.mean()
    for values in ({"damping1": 1e12}, {"length1": 1e12}, {"mass1": 1e-12, "inertia1": 1e-12}, {"length1": 1e150}):
        params = TwoLinkParams.from_mapping(values, base=base)
        assert np.all(np.isfinite(arm().weights(params)))


@pytest.mark.parametrize("values", ["abc", [("mass", 1.0)], 3.0, None])
def test_parameters_from_a_non_mapping_raise(values):
    base = Pendulum().distribution.mean()
    with pytest.raises(ValueError, match=r"parameters must be a mapping of parameter name -> real number, got"):
        PendulumParams.from_mapping(values, base=base)
