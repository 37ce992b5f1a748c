"""The learner registry: a learner defined in this file alone works with make_learner, load,
learner_names and presets; the built-in presets; config errors; what tldr_gym.meta imports."""

import ast
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from tldr_gym import meta
from tldr_gym.meta import (
    LearnerSpec,
    MetaLearner,
    Predictor,
    check_method,
    config_class,
    learner_names,
    learner_preset,
    learners_for,
    load,
    make_learner,
    register_learner,
    unregister_learner,
)
from tldr_gym.meta.maml import MAMLConfig
from tldr_gym.meta.tasks import experiment_system, grid_tasks
from tldr_gym.meta.tldr import TLDRConfig
from tldr_gym.meta.validation import config_from_dict

BUILTIN = ("tldr", "tldr-rb", "maml", "anil", "coda")


@dataclass
class ShrinkConfig:
    """The toy learner's one knob."""

    shrink: float = 0.5
    """weight of the support mean against the training mean"""
    seed: int = 0
    """unused"""


class Constant(Predictor):
    def __init__(self, y):
        self.y = np.asarray(y, dtype=np.float64)

    def predict(self, x):
        return np.tile(self.y, (np.atleast_2d(x).shape[0], 1))


class ShrunkMean(MetaLearner):
    """Predicts a constant: the training mean, moved towards the support mean when adapted."""

    name = "shrunk-mean"

    def __init__(self, input_dim, n_outputs, config=None):
        super().__init__(input_dim, n_outputs, config or ShrinkConfig())
        self.mean = np.zeros(self.n_outputs)

    def _meta_train(self, tasks, X, Y, M, progress):
        self.mean = np.concatenate([t.y for t in tasks]).mean(0)
        self.history.append({"step": 1, "n_tasks": len(tasks)})

    def _adapt(self, x, y):
        return Constant((1 - self.config.shrink) * self.mean + self.config.shrink * y.mean(0))

    def prior(self):
        return Constant(self.mean)

    def _checkpoint_tensors(self):
        return {"mean": torch.from_numpy(self.mean)}

    def _restore(self, header, tensors, where):
        self.mean = tensors["mean"].numpy().copy()


@pytest.fixture
def toy():
    spec = register_learner(
        LearnerSpec(
            "shrunk-mean",
            ShrinkConfig,
            ShrunkMean,
            presets={"dipole": {"rank": None, "config": {"shrink": 0.25}}},
            description="a constant",
        )
    )
    yield spec
    unregister_learner("shrunk-mean")


def test_a_learner_registered_here_works_everywhere(toy, tmp_path):
    assert learner_names() == (*BUILTIN, "shrunk-mean") and meta.METHODS == learner_names()
    assert check_method("shrunk-mean") == "shrunk-mean" and config_class("shrunk-mean") is ShrinkConfig
    rank, cfg = learner_preset("shrunk-mean", "dipole")
    assert (rank, cfg) == (None, {"shrink": 0.25})
    tasks = grid_tasks("dipole", n_points=49)
    learner = make_learner("shrunk-mean", 2, 1, rank, **cfg).meta_train(tasks)
    assert learner.input_std.shape == (2,) and learner.output_scale > 0  # the base's preamble ran
    path = learner.save(tmp_path / "toy", metadata={"system": "dipole"})
    back = load(path, method="shrunk-mean", system="dipole")
    assert isinstance(back, ShrunkMean) and back.config.shrink == 0.25 and back.history == learner.history
    x, y = tasks[0].x, tasks[0].y
    np.testing.assert_array_equal(back.adapt(x[:3], y[:3]).predict(x), learner.adapt(x[:3], y[:3]).predict(x))
    with pytest.raises(ValueError, match="unknown option"):
        learner.adapt(x[:3], y[:3], steps=3)
    with pytest.raises(ValueError, match="valid fields"):
        make_learner("shrunk-mean", 2, 1, None, shrinkage=1.0)


def test_unregistered_learner_is_gone_and_its_checkpoint_refused(tmp_path):
    spec = register_learner(LearnerSpec("shrunk-mean", ShrinkConfig, ShrunkMean))
    path = make_learner("shrunk-mean", 2, 1, None).meta_train(grid_tasks("dipole", n_points=49)).save(tmp_path / "t")
    unregister_learner(spec.name)
    assert learner_names() == BUILTIN
    with pytest.raises(
        ValueError, match="unknown method 'shrunk-mean'; valid methods are tldr, tldr-rb, maml, anil, coda"
    ):
        load(path)


def test_register_learner_refuses_duplicates_and_bad_specs(toy):
    with pytest.raises(ValueError, match="already registered"):
        register_learner(LearnerSpec("shrunk-mean", ShrinkConfig, ShrunkMean))
    with pytest.raises(ValueError, match="already registered"):
        register_learner(LearnerSpec("tldr", TLDRConfig, meta.tldr.TLDR))

    class Other(ShrunkMean):
        name = "other"

    bad = [
        (LearnerSpec("Other Name", ShrinkConfig, Other), "name"),
        (LearnerSpec("other", dict, Other), "dataclass"),
        (LearnerSpec("other", ShrinkConfig, object), "MetaLearner"),
        (LearnerSpec("wrong", ShrinkConfig, Other), "Other.name is 'other'"),
        (LearnerSpec("other", ShrinkConfig, Other, rank_field="rank"), "rank_field 'rank'"),
        (LearnerSpec("other", ShrinkConfig, Other, config_defaults={"bogus": 1}), "bogus"),
        (LearnerSpec("other", ShrinkConfig, Other, presets={"dipole": {"config": {}}}), "exactly the keys"),
        (LearnerSpec("other", ShrinkConfig, Other, presets={"dipole": {"rank": 3, "config": {}}}), "has no rank"),
        (
            LearnerSpec("other", ShrinkConfig, Other, presets={"dipole": {"rank": None, "config": {"shrnk": 1}}}),
            "preset 'dipole' is invalid.*shrnk",
        ),
    ]
    for spec, match in bad:
        with pytest.raises(ValueError, match=match):
            register_learner(spec)
    assert "other" not in learner_names()


def test_unknown_names_list_the_valid_ones():
    with pytest.raises(ValueError, match="unknown method 'reptile'; valid methods are tldr, tldr-rb, maml, anil, coda"):
        make_learner("reptile", 2, 1, 2)
    with pytest.raises(ValueError, match="valid targets are dipole, pendulum, acrobot, arm, tldr_gym/Pendulum-v0"):
        learner_preset("tldr", "cartpole")


def test_the_methods_that_apply_are_those_with_a_preset(toy):
    from tldr_gym.paper.experiments import check_methods, default_methods

    # tldr-rb reads a joint chain's (sin q, cos q, q', q''): the paper's chains, not the dipole
    assert learners_for("dipole") == ("tldr", "maml", "anil", "coda", "shrunk-mean")
    assert learners_for("acrobot") == ("tldr", "tldr-rb", "maml", "anil", "coda")
    assert default_methods("acrobot") == learners_for("acrobot") and learners_for("cartpole") == ()
    for system in ("pendulum", "acrobot", "arm"):
        assert learner_preset("tldr-rb", system)[0] == experiment_system(system).rank
    assert check_methods("dipole", ["coda", "shrunk-mean"]) == ("coda", "shrunk-mean")
    with pytest.raises(
        ValueError,
        match="method 'tldr-rb' does not apply to 'dipole'.*methods that apply to 'dipole' are tldr, maml, anil, coda",
    ):
        check_methods("dipole", ["tldr", "tldr-rb"])
    with pytest.raises(ValueError, match="shrunk-mean' does not apply to 'acrobot'.*are tldr, tldr-rb, maml"):
        check_methods("acrobot", ["shrunk-mean"])
    with pytest.raises(ValueError, match="methods is empty"):
        check_methods("dipole", [])
    with pytest.raises(ValueError, match="no preset for 'dipole'.*methods with a preset for 'dipole' are tldr, maml"):
        learner_preset("tldr-rb", "dipole")


def test_steps_cap_the_lbfgs_iterations():
    from tldr_gym.paper.experiments import IDENTIFY_PRESETS, learner_config

    assert learner_preset("tldr", "dipole")[1]["lbfgs_steps"] == 3000
    assert learner_config("dipole", "tldr", steps=500)["steps"] == 500
    assert learner_config("dipole", "tldr", steps=500)["lbfgs_steps"] == 500  # was 3000 (issue 20)
    assert learner_config("dipole", "tldr", steps=5000)["lbfgs_steps"] == 3000  # a cap, not a setting
    assert learner_config("dipole", "tldr", {"lbfgs_steps": 900}, steps=500)["lbfgs_steps"] == 900
    assert learner_config("dipole", "coda", steps=500) == {"steps": 500}  # no L-BFGS to cap
    base = IDENTIFY_PRESETS["acrobot"]
    assert learner_config("acrobot", "tldr", base=base)["lbfgs_steps"] == 10000
    assert learner_config("acrobot", "tldr", steps=40, base=base)["lbfgs_steps"] == 40


def test_system_presets_carry_the_paper_ranks():
    for system in ("dipole", "pendulum", "acrobot", "arm"):
        assert learner_preset("tldr", system)[0] == experiment_system(system).rank
        assert learner_preset("coda", system)[0] == experiment_system(system).rank
        assert learner_preset("maml", system)[0] is None and learner_preset("anil", system)[0] is None
    assert learner_preset("tldr", "acrobot")[1] == {
        "lbfgs_steps": 6000,
        "refine": "projected",
        "dtype": "float64",
        "hidden": (32, 32),
    }
    assert learner_preset("anil", "dipole")[1] == {"steps": 2000}


def test_env_presets_are_the_benchmarks_budgets():
    tldr = {"seed": 0, "lbfgs_steps": 300, "refine": "projected", "lbfgs_normalize": True}
    pend, chain = {"hidden": (32, 32), "seed": 0}, {"hidden": (64, 64), "seed": 0}
    expected = {
        "tldr_gym/Pendulum-v0": {
            "tldr": (3, {**tldr, "hidden": (32, 32), "steps": 1500}),
            "maml": (None, {**pend, "steps": 200}),
            "anil": (None, {**pend, "steps": 200, "head_only": True}),
            "coda": (3, {**pend, "steps": 1000}),
        },
    }
    for env in ("tldr_gym/TwoLinkArm-v0", "tldr_gym/Acrobot-v0"):
        expected[env] = {
            "tldr": (14, {**tldr, "hidden": (64, 64), "steps": 3000}),
            "maml": (None, {**chain, "steps": 300}),
            "anil": (None, {**chain, "steps": 300, "head_only": True}),
            "coda": (7, {**chain, "steps": 1500}),
        }
    for env, methods in expected.items():
        for method, preset in methods.items():
            assert learner_preset(method, env) == preset, (env, method)
            rank, cfg = learner_preset(method, env)
            assert make_learner(method, 8, 2, rank, **cfg).rank == rank


def test_presets_are_copies():
    _, cfg = learner_preset("tldr", "dipole")
    cfg["steps"] = 1
    assert learner_preset("tldr", "dipole")[1].get("steps") is None


def test_make_learner_rank_and_forced_fields():
    assert make_learner("maml", 2, 1, 5).rank is None  # no rank: ignored
    assert make_learner("coda", 2, 1, 3).config.context_dim == 3
    assert make_learner("anil", 2, 1, None).config.head_only
    with pytest.raises(ValueError, match="forces head_only = True"):
        make_learner("anil", 2, 1, None, head_only=False)
    with pytest.raises(ValueError, match="disagree"):
        make_learner("coda", 2, 1, 3, context_dim=4)
    with pytest.raises(ValueError, match="context_dim = 'auto' is invalid"):
        make_learner("coda", 2, 1, "auto")
    with pytest.raises(ValueError, match="unknown option"):
        make_learner("tldr", 2, 1, 2, steps=1).meta_train(grid_tasks("dipole", n_points=49), callbak=print)


@pytest.mark.parametrize(
    ("cls", "field", "value", "match"),
    [
        (TLDRConfig, "hidden", 16, r"hidden = 16 is invalid; expected a list of integers"),
        (TLDRConfig, "hidden", [16, 2.5], "hidden"),
        (TLDRConfig, "hidden", "16", "hidden"),
        (TLDRConfig, "steps", 3.5, r"steps = 3.5 is invalid; valid range is integers >= 0"),
        (TLDRConfig, "steps", True, "steps"),
        (TLDRConfig, "affine", "yes", "affine = 'yes' is invalid; valid values are true and false"),
        (TLDRConfig, "lbfgs_normalize", 1, "lbfgs_normalize"),
        (TLDRConfig, "activation", ["tanh"], "activation = \\['tanh'\\] is invalid; expected a string"),
        (TLDRConfig, "lr", "0.1", r"lr = '0.1' is invalid; valid range is \(0, inf\)"),
        (TLDRConfig, "rank", "3", "rank = '3' is invalid"),
        (TLDRConfig, "noise_var", "none", "noise_var"),
        (MAMLConfig, "first_order", "true", "first_order = 'true' is invalid; valid values are true and false"),
        (MAMLConfig, "inner_steps", 2.0, "inner_steps"),
    ],
)
def test_config_values_of_the_wrong_kind_name_the_field(cls, field, value, match):
    with pytest.raises(ValueError, match=match):
        config_from_dict(cls, {field: value})
    with pytest.raises(ValueError, match=match):
        cls(**{field: value})


def test_config_from_dict_accepts_json_lists_and_refuses_non_mappings():
    assert config_from_dict(TLDRConfig, {"hidden": [4, 4], "noise_var": None}).hidden == (4, 4)
    with pytest.raises(ValueError, match="needs a mapping"):
        config_from_dict(TLDRConfig, [("hidden", [4])])


def test_meta_never_imports_envs_controllers_or_evaluation():
    """``tldr_gym.meta`` stays below the envs, controllers and evaluation: no import of them."""
    banned = ("tldr_gym.envs", "tldr_gym.controllers", "tldr_gym.evaluation", "tldr_gym.cli")
    root = Path(meta.__file__).parent
    offenders = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            offenders += [
                f"{path.relative_to(root)}:{node.lineno} {n}"
                for n in names
                if any(n == b or n.startswith(b + ".") for b in banned)
            ]
    assert not offenders, offenders
    assert len(list(root.rglob("*.py"))) >= 15  # the walk saw the package, subpackages included


def test_fewshot_plot_ticks_the_shot_counts_and_explains_its_marks():
    import matplotlib

    matplotlib.use("Agg")
    from tldr_gym.paper.experiments import fewshot_figure, method_color

    shots = [1, 2, 3, 5, 10, 20, 50]
    rows = [
        {"method": m, "shots": s, "min": 0.5 / s, "median": 1.0 / s, "max": 2.0 / s}
        for m in ("tldr", "maml", "coda")
        for s in shots
    ]
    fig = fewshot_figure({"system": "dipole", "rank": 2, "results": rows})
    ax = fig.axes[0]
    fig.canvas.draw()
    assert [t.get_text() for t in ax.get_xticklabels()] == [str(s) for s in shots]
    assert ax.xaxis.get_minor_ticks() == [] or not any(t.label1.get_text() for t in ax.xaxis.get_minor_ticks())
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == ["TLDR", "MAML", "CODA", "min-max over test tasks", "r = 2"]
    colors = [method_color(m) for m in ("tldr", "maml", "anil", "coda")]
    assert len(set(colors)) == 4 and [line.get_color() for line in ax.get_lines()[:3]] == [
        colors[0],
        colors[1],
        colors[3],
    ]
