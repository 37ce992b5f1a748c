"""The import paths of the layout before 0.2 keep working for one release, each with a
DeprecationWarning naming the new path, and resolve to the very objects of the new modules."""

import importlib
import sys
import warnings

import pytest

import tldr_gym
from tldr_gym._moved import MOVED_MODULES, MOVED_NAMES


def fresh_import(name: str):
    sys.modules.pop(name, None)
    return importlib.import_module(name)


@pytest.mark.parametrize("old", sorted(MOVED_MODULES))
def test_an_old_module_path_warns_and_resolves_in_the_new_modules(old):
    with pytest.warns(DeprecationWarning, match=f"{old} moved to "):
        module = fresh_import(old)
    targets = [importlib.import_module(t) for t in MOVED_MODULES[old]]
    public = [n for t in targets for n in getattr(t, "__all__", [n for n in vars(t) if not n.startswith("_")])]
    assert public
    for name in public:
        owner = next(t for t in targets if hasattr(t, name))
        assert getattr(module, name) is getattr(owner, name)
    with pytest.raises(AttributeError, match="has no attribute 'no_such_name'"):
        module.no_such_name  # noqa: B018


def test_the_split_modules_keep_every_name_they_had():
    # names that left evaluation/batched.py, methods.py and rl.py for other modules
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from tldr_gym.evaluation.batched import BatchedTrackingController, batched_policy, rollout_batch
        from tldr_gym.evaluation.methods import episode_metrics, make_policy
        from tldr_gym.evaluation.rl import RL_METHODS, load_policy, train_rl
    from tldr_gym.evaluation.loop import rollout_batch as new_rollout_batch
    from tldr_gym.evaluation.metrics import episode_metrics as new_metrics
    from tldr_gym.policies import methods, rl_checkpoints
    from tldr_gym.policies.batched import BatchedTrackingController as new_controller
    from tldr_gym.training import rl

    assert rollout_batch is new_rollout_batch and batched_policy is methods.batched_policy
    assert BatchedTrackingController is new_controller
    assert episode_metrics is new_metrics and make_policy is methods.make_policy
    assert RL_METHODS is rl_checkpoints.RL_METHODS and load_policy is rl_checkpoints.load_policy
    assert train_rl is rl.train_rl


@pytest.mark.parametrize("module, name", [(m, n) for m, names in MOVED_NAMES.items() for n in names])
def test_a_name_that_left_a_package_warns_and_is_the_new_one(module, name):
    package = importlib.import_module(module)
    with pytest.warns(DeprecationWarning, match=f"{module}.{name} moved to"):
        value = getattr(package, name)
    assert value is getattr(importlib.import_module(MOVED_NAMES[module][name]), name)


def test_new_paths_do_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        for name in ("tldr_gym.policies", "tldr_gym.training", "tldr_gym.benchmark", "tldr_gym.paper"):
            importlib.import_module(name)
        from tldr_gym.evaluation import EvaluateConfig, evaluate  # noqa: F401
        from tldr_gym.meta import load  # noqa: F401
        from tldr_gym.policies import make_policy  # noqa: F401
    assert tldr_gym.__version__


def test_the_docs_list_every_old_path():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "extending.md").read_text()
    section = text[text.index("## Import paths before 0.2") :]
    for old in MOVED_MODULES:
        package, _, leaf = old.rpartition(".")
        assert f"`{old}`" in section or f"`.{leaf}`" in section, old
