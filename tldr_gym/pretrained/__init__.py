"""Small pretrained checkpoints shipped with the package: the benchmark's models, one per env and
learned method, so a model is at hand right after installation.

>>> from tldr_gym import pretrained
>>> learner = pretrained.load("TwoLinkArm-v0", "tldr")        # or "tldr_gym/TwoLinkArm-v0"
>>> pretrained.available()                                     # [("tldr_gym/Pendulum-v0", "tldr"), ...]

Each one is exactly what ``tldr-gym train --env ID --method M`` trains today (its training spec
is in the checkpoint's metadata; ``tests/test_pretrained.py`` checks it against the current
code). ``scripts/make_pretrained.py`` retrains them all; ``index.json`` holds the tracking error
each reached when it was made (``tldr-gym evaluate``, K = r, the first episodes of the test split).

The RL baselines (``ppo``, ``ppo-residual``: :mod:`tldr_gym.training.rl`) are shipped beside
them, each a ``policy.safetensors`` and the ``config.json`` that made it
(``scripts/train_rl_baselines.py`` trains them; ``tests/test_rl_baselines.py`` checks them);
``tldr_gym.policies.make_policy(method, env, checkpoints="pretrained")`` builds their policy.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

ROOT = Path(__file__).parent
INDEX = ROOT / "index.json"


def env_id(env: str) -> str:
    """The full id of ``env`` (``TwoLinkArm-v0`` or ``tldr_gym/TwoLinkArm-v0``); an unknown one raises."""
    from tldr_gym.envs import env_ids, env_spec

    full = env if "/" in env else f"tldr_gym/{env}"
    if full not in env_ids():
        env_spec(env)  # raises, listing the valid ids
    return full


def path(env: str, method: str) -> Path:
    """The directory of the pretrained ``method`` checkpoint for ``env`` (``TwoLinkArm-v0`` or a full id)."""
    full = env_id(env)
    directory = ROOT / full.split("/")[-1] / method
    if not (directory / "config.json").is_file():
        have = ", ".join(f"{e.split('/')[-1]}/{m}" for e, m in available())
        raise ValueError(f"no pretrained checkpoint {full.split('/')[-1]}/{method}; shipped are {have or 'none'}")
    return directory


def load(env: str, method: str) -> Any:
    """The pretrained learner of ``method`` for ``env``, validated against both.

    An RL baseline is a policy, not a learner: build it with
    ``tldr_gym.policies.make_policy(method, env, checkpoints="pretrained")`` (this package holds
    files and the learners' loader, below the policies)."""
    from tldr_gym.meta import load as load_checkpoint

    directory = path(env, method)
    if (directory / "policy.safetensors").is_file():  # the RL checkpoints' weights file
        raise ValueError(
            f"{method!r} is an RL policy, not a learner: build it with "
            f"tldr_gym.policies.make_policy({method!r}, gym.make({env_id(env)!r}), checkpoints='pretrained')"
        )
    return load_checkpoint(directory, method=method, env_id=env_id(env))


def available() -> list[tuple[str, str]]:
    """(env id, method) of every shipped checkpoint."""
    return [(f"tldr_gym/{d.parent.name}", d.name) for d in sorted(ROOT.glob("*/*")) if (d / "config.json").is_file()]


def index() -> dict[tuple[str, str], Any]:
    """What each shipped checkpoint reached when it was made (see the module docstring), keyed as
    :func:`available` lists them: (env id, method)."""
    return {(f"tldr_gym/{k.split('/')[0]}", k.split("/")[1]): v for k, v in index_file().items()}


def index_file() -> dict[str, Any]:
    """``index.json`` as written: keyed ``<env name>/<method>`` (``TwoLinkArm-v0/tldr``)."""
    return json.loads(INDEX.read_text()) if INDEX.is_file() else {}
