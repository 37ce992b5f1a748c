"""Import paths of the layout before 0.2 (issue 23), kept working for one release with a
``DeprecationWarning``: ``tldr_gym.evaluation.methods`` and the rest, and the names that left a
package that still exists (``from tldr_gym.evaluation import make_policy``).

An old module path imports as a stand-in module whose names resolve, on first use, in the new
modules listed for it (several where one old module was split). The new modules are named by
string and imported only when an old path is used: this table points at them, it does not make
the package depend on them (the layer contract, ``.importlinter``, is about the code's own
imports). Remove the table in the release after 0.2.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings
from typing import Any

#: old module path -> the modules now holding its names, searched in order
MOVED_MODULES: dict[str, tuple[str, ...]] = {
    "tldr_gym.evaluation.policy": ("tldr_gym.policies.policy",),
    "tldr_gym.evaluation.methods": ("tldr_gym.policies.methods", "tldr_gym.evaluation.metrics"),
    "tldr_gym.evaluation.batched": (
        "tldr_gym.policies.batched",
        "tldr_gym.evaluation.loop",
        "tldr_gym.policies.methods",
    ),
    "tldr_gym.evaluation.batched_learned": ("tldr_gym.policies.batched_learned",),
    "tldr_gym.evaluation.measured": ("tldr_gym.policies.measured",),
    "tldr_gym.evaluation.rl_obs": ("tldr_gym.policies.rl",),
    "tldr_gym.evaluation.rl": ("tldr_gym.training.rl", "tldr_gym.policies.rl_checkpoints"),
    "tldr_gym.evaluation.data": ("tldr_gym.training.transitions",),
    "tldr_gym.evaluation.training": ("tldr_gym.training.learners",),
    "tldr_gym.evaluation.tuning": ("tldr_gym.training.tuning",),
    "tldr_gym.evaluation.tuned": ("tldr_gym.training.tuned",),
    "tldr_gym.evaluation.identification": ("tldr_gym.training.identification",),
    "tldr_gym.evaluation.suite": ("tldr_gym.benchmark.suite",),
    "tldr_gym.meta.experiments": ("tldr_gym.paper.experiments",),
    "tldr_gym.meta.common": ("tldr_gym.meta.validation",),
    "tldr_gym.meta.data": ("tldr_gym.meta.tasks",),
    "tldr_gym.meta.gradient_common": ("tldr_gym.meta.gradient",),
}

#: package or module that still exists -> {name that left it: the module holding it now}
MOVED_NAMES: dict[str, dict[str, str]] = {
    "tldr_gym.evaluation": {
        **dict.fromkeys(
            ("MethodSpec", "MethodContext", "register_method", "method_names", "get_method", "make_policy"),
            "tldr_gym.policies.methods",
        ),
        **dict.fromkeys(("Policy", "BasePolicy", "ControllerPolicy"), "tldr_gym.policies.policy"),
        **dict.fromkeys(("training_spec", "train_for_env"), "tldr_gym.training.learners"),
        **dict.fromkeys(("RLConfig", "train_rl"), "tldr_gym.training.rl"),
        **dict.fromkeys(("SuiteConfig", "run_suite"), "tldr_gym.benchmark.suite"),
    },
    "tldr_gym.meta.registry": dict.fromkeys(("load", "checkpoint_info"), "tldr_gym.meta.checkpoints"),
    "tldr_gym.compiled": dict.fromkeys(("warm_up", "main"), "tldr_gym.evaluation.warmup"),
}


def _stacklevel() -> int:
    """The stack level of the first frame outside this module and the import machinery."""
    frame: types.FrameType | None = sys._getframe(1)
    level = 1
    while frame is not None and (
        frame.f_code.co_filename == __file__ or frame.f_code.co_filename.startswith("<frozen importlib")
    ):
        frame, level = frame.f_back, level + 1
    return level


def _warn(old: str, new: str) -> None:
    warnings.warn(
        f"{old} moved to {new} (tldr-gym 0.2); the old path works for one release",
        DeprecationWarning,
        stacklevel=_stacklevel(),
    )


def moved_name(module: str, name: str) -> Any:
    """``name`` of the existing ``module`` that moved, with a ``DeprecationWarning`` (for the
    module's ``__getattr__``); ``AttributeError`` when ``name`` never was there."""
    target = MOVED_NAMES.get(module, {}).get(name)
    if target is None:
        raise AttributeError(f"module {module!r} has no attribute {name!r}")
    _warn(f"{module}.{name}", f"{target}.{name}")
    return getattr(importlib.import_module(target), name)


class _StandIn(types.ModuleType):
    """An old module path: its names resolve in the new modules, in order."""

    def __init__(self, name: str, targets: tuple[str, ...]):
        super().__init__(name, f"Moved to {', '.join(targets)} (deprecated path).")
        self.__targets = targets

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        for target in self.__targets:
            module = importlib.import_module(target)
            if hasattr(module, name):
                return getattr(module, name)
        raise AttributeError(
            f"module {self.__name__!r} (moved to {', '.join(self.__targets)}) has no attribute {name!r}"
        )

    def __dir__(self) -> list[str]:
        return sorted({n for t in self.__targets for n in dir(importlib.import_module(t))})


class _Loader(importlib.abc.Loader):
    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        targets = MOVED_MODULES[spec.name]
        _warn(spec.name, " and ".join(targets))
        return _StandIn(spec.name, targets)

    def exec_module(self, module: types.ModuleType) -> None:
        pass


class _Finder(importlib.abc.MetaPathFinder):
    """Last on ``sys.meta_path``: consulted only for a path no file provides."""

    def find_spec(self, fullname: str, path: Any = None, target: Any = None) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MOVED_MODULES:
            return None
        return importlib.machinery.ModuleSpec(fullname, _Loader())


def install() -> None:
    """Put the finder of the old paths on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.append(_Finder())
