"""One name, one thing: a package's exported names never change with what was imported before.

A package attribute that names both an exported object and a submodule is the object until the
submodule is imported, then the module (the import system sets the attribute). No package of
tldr_gym may export a name that is also one of its submodules."""

import importlib
import inspect
import pkgutil
import subprocess
import sys

import tldr_gym


def packages() -> list[str]:
    names = ["tldr_gym"] + [m.name for m in pkgutil.walk_packages(tldr_gym.__path__, "tldr_gym.") if m.ispkg]
    return sorted(names)


def exported(package) -> set[str]:
    return set(getattr(package, "__all__", ())) | set(getattr(package, "_LAZY", {}))


def test_no_exported_name_is_a_submodule():
    clashes = []
    for name in packages():
        package = importlib.import_module(name)
        submodules = {m.name for m in pkgutil.iter_modules(package.__path__)}
        clashes += [f"{name}.{n}" for n in sorted(exported(package) & submodules)]
    assert clashes == []


def test_lazy_names_are_their_objects_after_every_submodule_is_imported():
    from tldr_gym.evaluation import rollout

    assert inspect.isfunction(rollout) and rollout.__module__ == "tldr_gym.evaluation.loop"
    for module in pkgutil.walk_packages(tldr_gym.__path__, "tldr_gym."):
        importlib.import_module(module.name)
    evaluation = importlib.import_module("tldr_gym.evaluation")
    assert evaluation.rollout is rollout
    for name in packages():
        package = importlib.import_module(name)
        for attr, submodule in getattr(package, "_LAZY", {}).items():
            # a lazy table names its submodules relative to the package or in full
            source = importlib.import_module(submodule if submodule.startswith("tldr_gym.") else f"{name}.{submodule}")
            assert getattr(package, attr) is getattr(source, attr), f"{name}.{attr}"


def test_rollout_is_the_function_whatever_is_imported_first():
    # a fresh interpreter: the submodule imported before the package attribute is first read
    code = (
        "import tldr_gym.evaluation.loop, tldr_gym.evaluation.episode, tldr_gym.policies.batched\n"
        "import inspect, tldr_gym.evaluation as e\n"
        "from tldr_gym.evaluation import rollout\n"
        "assert inspect.isfunction(e.rollout) and e.rollout is rollout, e.rollout\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
