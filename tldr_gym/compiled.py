"""Numba's compiled kernels: a one-line notice the first time they compile, and a warm-up.

The control loop's kernels (:mod:`tldr_gym.controllers.law_kernels`, :mod:`tldr_gym.controllers.rls`,
TLDR's network pass in :mod:`tldr_gym.meta.nets`, the batched env step in
:mod:`tldr_gym.envs.vector_kernels`) are compiled on their first call and cached on disk
(Numba's ``cache=True``: beside the sources, or under ``NUMBA_CACHE_DIR``). A fresh install
spends about 30 s of its first episode compiling them; :func:`notice_compilation` says so on
stderr, once per process, when a kernel starts compiling (Numba's cache held no valid entry).
``python -m tldr_gym.compiled`` (what ``make install`` runs) compiles them all ahead.
"""

from __future__ import annotations

import importlib
import sys
import time
from collections.abc import Iterable
from types import ModuleType

#: the modules holding the control loop's kernels
KERNEL_MODULES = (
    "tldr_gym.controllers.law_kernels",
    "tldr_gym.controllers.rls",
    "tldr_gym.meta.nets",
    "tldr_gym.envs.vector_kernels",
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


def warm_up(progress: bool = True) -> float:
    """Compile every kernel with the argument types the benchmark uses: per env, a short episode
    under the regressor (computed torque / PFL + RLS) and under the shipped TLDR model (its NumPy
    network pass), then a batched evaluation of both (the vector env, the batched laws and RLS,
    the model scores). Returns the seconds it took."""
    import tempfile

    import gymnasium as gym

    from tldr_gym import pretrained
    from tldr_gym.envs import env_ids
    from tldr_gym.evaluation.harness import EvaluateConfig, evaluate
    from tldr_gym.evaluation.loop import rollout
    from tldr_gym.evaluation.methods import make_policy

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="tldr-gym-warm-up-") as tmp:
        for env_id in env_ids():
            if progress:
                print(f"  {env_id}", flush=True)
            methods = ["regressor"] + (["tldr"] if (env_id, "tldr") in pretrained.available() else [])
            env = gym.make(env_id)
            for method in methods:
                policy = make_policy(method, env, checkpoints=pretrained.ROOT / env_id.split("/")[-1])
                rollout(env, policy, seed=0, max_steps=20)
            env.close()
            out = f"{tmp}/{env_id.split('/')[-1]}"
            evaluate(
                EvaluateConfig(
                    env_id,
                    methods,
                    out,
                    episodes=2,
                    checkpoints=str(pretrained.ROOT / env_id.split("/")[-1]),
                    n_jobs=1,
                    batch_size=2,
                    progress=False,
                )
            )
    return time.perf_counter() - t0


def main() -> int:
    cold = cold_kernels()
    if not cold:
        print("tldr-gym: the control kernels are compiled (Numba's cache is warm)")
        return 0
    from tldr_gym import compiled  # the module the kernels report to (this file may run as __main__)

    compiled._announced = True  # the line below says it
    print(f"tldr-gym: compiling {len(cold)} control kernels once (about 30 s; cached afterwards)", flush=True)
    seconds = warm_up()
    left = cold_kernels()
    print(f"tldr-gym: compiled in {seconds:.0f} s" + (f"; still not cached: {', '.join(left)}" if left else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
