"""The benchmark (``tldr-gym benchmark``, ``make benchmark``): train or reuse every model, evaluate
every method on every env, split, reference, sensing mode and scenario, and report.

:mod:`~tldr_gym.benchmark.suite` holds :class:`SuiteConfig` and :func:`run_suite`; it drives
:mod:`tldr_gym.training` and :mod:`tldr_gym.evaluation`, which sit below it.
"""

from tldr_gym._lazy import lazy_names

_LAZY = {"SuiteConfig": "suite", "run_suite": "suite"}


__getattr__ = lazy_names(__name__, _LAZY)

__all__ = list(_LAZY)
