"""Running episodes and scoring them: the rollout loops, episodes as jobs, the resumable parallel
harness (``tldr-gym evaluate``) and its reports.

Submodules: :mod:`~tldr_gym.evaluation.loop` (the episode loop, one episode or a batch in
lockstep), :mod:`~tldr_gym.evaluation.episode` (one seeded episode as a job; the payload
scenario), :mod:`~tldr_gym.evaluation.metrics` (per-episode tracking metrics),
:mod:`~tldr_gym.evaluation.harness` (``tldr-gym evaluate``), :mod:`~tldr_gym.evaluation.report`
(tables and plots) and :mod:`~tldr_gym.evaluation.warmup` (compiling the kernels ahead). The
policies it runs are built in :mod:`tldr_gym.policies`; training sits above it
(:mod:`tldr_gym.training`), the benchmark above both (:mod:`tldr_gym.benchmark`).

Importing this package is cheap; the names below load their submodule on first use. No name here
is also a submodule's (``tldr_gym.evaluation.rollout`` is the function, whatever was imported
before; ``tests/test_package_names.py`` checks every package).
"""

from tldr_gym._lazy import lazy_names

_LAZY = {
    "EpisodeJob": "episode",
    "run_job": "episode",
    "SCENARIOS": "episode",
    "EvaluateConfig": "harness",
    "evaluate": "harness",
    "BACKENDS": "harness",
    "Episode": "loop",
    "Event": "loop",
    "rollout": "loop",
    "rollout_batch": "loop",
    "episode_metrics": "metrics",
}


__getattr__ = lazy_names(__name__, _LAZY)

__all__ = list(_LAZY)
