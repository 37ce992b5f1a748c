"""Numba's compiled kernels: which are cached, and a one-line notice the first time they compile.

The control loop's kernels (:mod:`tldr_gym.controllers.law_kernels`, :mod:`tldr_gym.controllers.rls`,
the swing-up planner's backward pass in :mod:`tldr_gym.controllers.trajectory`,
TLDR's network pass in :mod:`tldr_gym.meta.nets`, the batched env step in
:mod:`tldr_gym.envs.vector_kernels`) are compiled on their first call and cached on disk
(Numba's ``cache=True``: beside the sources, or under ``NUMBA_CACHE_DIR``). A fresh install
spends about 30 s of its first episode compiling them; :func:`notice_compilation` says so on
stderr, once per process, when a kernel starts compiling (Numba's cache held no valid entry).
``python -m tldr_gym.evaluation.warmup`` (what ``make install`` runs) compiles them all ahead,
by running short episodes.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Iterable
from types import ModuleType
from typing import Any

#: the modules holding the control loop's kernels
KERNEL_MODULES = (
    "tldr_gym.controllers.law_kernels",
    "tldr_gym.controllers.rls",
    "tldr_gym.controllers.trajectory",
    "tldr_gym.meta.nets",
    "tldr_gym.envs.vector_kernels",
    "tldr_gym.policies.rl_actor",
)
NOTICE = "tldr-gym: compiling the control kernels once (about 30 s; cached afterwards)"

_announced = False


def _dispatchers(module: ModuleType) -> list:
    from numba.core.registry import CPUDispatcher

    return [v for v in vars(module).values() if isinstance(v, CPUDispatcher) and v.__module__ == module.__name__]


def _cached(dispatcher) -> bool:
    """Whether Numba's on-disk cache holds a valid entry for ``dispatcher`` (its index exists and
    matches the source file); a dispatcher Numba cannot inspect counts as cached."""
    try:
        return bool(dispatcher._cache._cache_file._load_index())
    except Exception:  # Numba's internals moved: no notice rather than a wrong one
        return True


def cold_kernels(modules: Iterable[str] = KERNEL_MODULES) -> list[str]:
    """``module.function`` of every kernel of ``modules`` with no valid cache entry."""
    cold = []
    for name in modules:
        module = importlib.import_module(name)
        cold += [f"{name}.{d.__name__}" for d in _dispatchers(module) if not _cached(d)]
    return cold


_listening = False


def notice_compilation() -> None:
    """Print :data:`NOTICE` to stderr when a tldr-gym kernel starts compiling (Numba found no
    valid cache entry for it): once per process. Each kernel module calls this on import."""
    global _listening
    if _listening:
        return
    from numba.core import event

    class Notice(event.Listener):
        """The first compilation of a tldr-gym kernel prints :data:`NOTICE`."""

        def on_start(self, ev: event.Event) -> None:
            global _announced
            func = getattr(ev.data.get("dispatcher"), "py_func", None)
            if not _announced and getattr(func, "__module__", "").startswith("tldr_gym."):
                _announced = True
                print(NOTICE, file=sys.stderr, flush=True)

        def on_end(self, ev: event.Event) -> None:
            pass

    event.register("numba:compile", Notice())
    _listening = True


def __getattr__(name: str) -> Any:  # names that moved out in 0.2, deprecated
    from tldr_gym._moved import moved_name

    return moved_name("tldr_gym.compiled", name)


if __name__ == "__main__":  # `python -m tldr_gym.compiled`, before 0.2: now tldr_gym.evaluation.warmup
    from tldr_gym._moved import moved_name

    sys.exit(moved_name("tldr_gym.compiled", "main")())
