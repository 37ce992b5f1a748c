"""The benchmark (``tldr-gym benchmark``, ``make benchmark``): train or reuse every model, evaluate
every method on every env, split, reference, sensing mode and scenario, and report.

:mod:`~tldr_gym.benchmark.suite` holds :class:`SuiteConfig` and :func:`run_suite`; it drives
:mod:`tldr_gym.training` and :mod:`tldr_gym.evaluation`, which sit below it.
"""

_LAZY = {"SuiteConfig": "suite", "run_suite": "suite"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"tldr_gym.benchmark.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'tldr_gym.benchmark' has no attribute {name!r}")


__all__ = list(_LAZY)
