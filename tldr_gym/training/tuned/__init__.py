"""Hyper-parameters chosen by ``tldr-gym tune``, shipped as data: one JSON file per env and method,
``tldr_gym/training/tuned/<env name>/<method>.json``.

>>> from tldr_gym.training.tuned import tuned_config
>>> tuned = tuned_config("tldr_gym/Pendulum-v0", "maml")   # None when that pair was never tuned
>>> tuned["rank"], tuned["config"]                          # what learner_preset returns, tuned

Each file holds the chosen ``rank`` and ``config`` (every config field the trial trained with),
its validation score and the unadapted prior's, the current preset's score on the same
validation episodes, the trial counts, the wall times and the command that reruns the search
(``tldr-gym tune ... --write-tuned`` writes it).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

ROOT = Path(__file__).parent
#: what a tuned-config file must hold
KEYS = ("env_id", "method", "rank", "config", "score", "trials", "wall_time", "command")


def tuned_path(env_id: str, method: str, root: str | Path | None = None) -> Path:
    """Where the tuned config of ``method`` for ``env_id`` lives (whether or not it exists)."""
    from tldr_gym.envs import env_spec
    from tldr_gym.meta.registry import check_method

    name = env_spec(env_id).name
    check_method(method)
    return Path(root if root is not None else ROOT) / name / f"{method}.json"


def _check(data: Any, env_id: str, method: str, where: Path) -> dict[str, Any]:
    from tldr_gym.meta.registry import config_class, get_learner
    from tldr_gym.meta.validation import config_from_dict

    if not isinstance(data, dict) or any(k not in data for k in KEYS):
        raise ValueError(f"tuned config {where} is invalid; it must be an object with the keys {', '.join(KEYS)}")
    if (data["env_id"], data["method"]) != (env_id, method):
        raise ValueError(f"tuned config {where} is for {data['method']} on {data['env_id']}, not {method} on {env_id}")
    values = dict(data["config"])
    rank_field = get_learner(method).rank_field
    if rank_field is not None:
        values[rank_field] = data["rank"]
    try:
        config_from_dict(config_class(method), values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"tuned config {where} is invalid: {exc}") from None
    return data


def tuned_config(env_id: str, method: str, root: str | Path | None = None) -> dict[str, Any] | None:
    """The config ``tldr-gym tune`` chose for ``method`` on ``env_id`` (see the module docstring),
    or None if none is shipped. Unknown env ids or methods raise ``ValueError`` listing the valid
    ones; a malformed file raises ``ValueError`` naming it."""
    path = tuned_path(env_id, method, root)
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"tuned config {path} is unreadable: {exc}") from None
    return _check(data, env_id, method, path)


def write_tuned(best: Mapping[str, Any], root: str | Path | None = None) -> Path:
    """Write the chosen config of a search (``best.json``'s content) as the tuned config of its
    env and method; returns the file written. A search with no completed trial raises."""
    if "config" not in best:
        raise ValueError(f"the search of {best.get('method')} on {best.get('env_id')} has no completed trial to write")
    path = tuned_path(best["env_id"], best["method"], root)
    keep = (*KEYS, "params", "prior_score", "adapting_helps", "validation", "preset", "better_than_preset", "space")
    data = {k: best[k] for k in keep if k in best}
    if isinstance(data.get("preset"), Mapping):
        data["preset"] = {
            k: v
            for k, v in data["preset"].items()
            if k in ("score", "prior_score", "train_time", "rank", "config", "failure")
        }
    _check(data, best["env_id"], best["method"], path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from tldr_gym.outputs import write_text

    write_text(path, json.dumps(data, indent=1) + "\n")
    return path
