"""Training for an env: the data, the meta-learned models, the RL baselines, the searches.

- :mod:`~tldr_gym.training.transitions`: meta-training data collected from an env's episodes
  (one task per episode: the transitions of a controller tracking a reference).
- :mod:`~tldr_gym.training.learners`: :func:`train_for_env`, the model the benchmark uses for an
  env (its data, preset or tuned config; ``tldr-gym train --env``).
- :mod:`~tldr_gym.training.rl`: the stable-baselines3 baselines (``tldr-gym train-rl``).
- :mod:`~tldr_gym.training.tuning` and :mod:`~tldr_gym.training.tuned`: the hyper-parameter
  searches (``tldr-gym tune``) and the configs they chose, shipped as data.
- :mod:`~tldr_gym.training.identification`: physical parameters read back from a model trained
  on an env (``tldr-gym identify --env``).

Training scores candidates by running episodes, so it sits above :mod:`tldr_gym.evaluation`.
Importing this package is cheap; the names below load their submodule on first use.
"""

from tldr_gym._lazy import lazy_names

_LAZY = {
    "env_tasks": "transitions",
    "collect_training_data": "transitions",
    "load_training_data": "transitions",
    "training_spec": "learners",
    "train_for_env": "learners",
    "RLConfig": "rl",
    "train_rl": "rl",
    "TuneConfig": "tuning",
    "tune": "tuning",
    "tuned_config": "tuned",
}


__getattr__ = lazy_names(__name__, _LAZY)

__all__ = list(_LAZY)
