"""Meta-training for an env: the one recipe behind ``tldr-gym train --env`` and the benchmark.

A training spec is the env's data spec (:func:`tldr_gym.training.transitions.data_spec`) plus the
learner's preset for that env (:func:`tldr_gym.meta.registry.learner_preset`): rank and config.
``tldr-gym train --env ID --method M`` and ``tldr-gym benchmark`` build the same spec, so they
train the same model; the spec is saved in the checkpoint (``metadata["training"]``) and a
checkpoint whose spec is unchanged is reused.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from tldr_gym.defaults import DEFAULTS
from tldr_gym.training.transitions import collect_training_data, data_spec, load_training_data

#: Per-method departures from the env's data spec (:func:`~tldr_gym.training.transitions.data_spec`'s
#: arguments): the rigid-body-structured TLDR also learns from designed states over the whole
#: operating box, which its exact extrapolation in ``q'`` and ``q''`` can use, on 40 tasks (its
#: training time is linear in the rows; 40 tasks of 400 rows train in under 2 minutes on one core)
METHOD_DATA: dict[str, dict[str, Any]] = {"tldr-rb": {"designed_states": 200, "n_tasks": 40}}
#: ``--quick``: tiny budgets (a smoke test of the pipeline; its models are not results)
QUICK_CONFIG: dict[str, Any] = {"hidden": (8, 8), "steps": 30, "lbfgs_steps": 0}
QUICK_STEPS: dict[str, int] = {"maml": 5, "anil": 5}


def training_spec(
    env_id: str,
    method: str,
    quick: bool = False,
    seed: int = DEFAULTS.seed,
    friction: tuple[float, float] | None = None,
    tuned: bool = True,
) -> dict[str, Any]:
    """What ``method`` trains on for ``env_id``: its rank, config and data spec (plain JSON data);
    ``friction``: data of the env with that Coulomb friction range (the friction scenario's models).

    ``tuned``: the rank and config ``tldr-gym tune`` chose for the pair
    (:func:`tldr_gym.training.tuned.tuned_config`) instead of the registry's preset, when one is
    shipped and it scored better than the preset on the same validation episodes; the spec then
    says so (``spec["tuned"]``: the search's trials, scores and command). Quick runs, and
    ``tuned=False`` (the searches themselves), always take the preset."""
    import dataclasses

    from tldr_gym.envs import env_spec
    from tldr_gym.meta.registry import config_class, learner_preset
    from tldr_gym.training.tuned import tuned_config

    env = env_spec(env_id)
    rank, config = learner_preset(method, env_id)
    chosen = tuned_config(env_id, method) if tuned and not quick else None
    if chosen is not None and not chosen.get("better_than_preset", False):
        chosen = None
    if chosen is not None:
        rank, config = chosen["rank"], chosen["config"]
    config = dict(config)
    if "seed" in {f.name for f in dataclasses.fields(config_class(method))}:
        config["seed"] = seed
    if quick:
        fields = {f.name for f in dataclasses.fields(config_class(method))}
        small = {**QUICK_CONFIG, "steps": QUICK_STEPS.get(method, QUICK_CONFIG["steps"])}
        config.update({k: v for k, v in small.items() if k in fields})
    config = {k: list(v) if isinstance(v, tuple) else v for k, v in config.items()}
    spec = {
        "env_id": env_id,
        "method": method,
        "rank": int(rank) if rank is not None else env.rank,
        "config": config,
        "data": data_spec(env_id, quick=quick, seed=seed, friction=friction, **METHOD_DATA.get(method, {})),
        "quick": bool(quick),
    }
    if chosen is not None:  # only then: a preset's spec (and its shipped checkpoint) stays as it was
        spec["tuned"] = {
            "trials": int(chosen["trials"]["finished"]),
            "score": float(chosen["score"]),
            "preset_score": float(chosen["preset"]["score"]),
            "command": chosen["command"],
        }
    return spec


def trained_spec(directory: str | Path) -> dict[str, Any] | None:
    """The training spec a checkpoint directory records (None if there is no valid checkpoint)."""
    from tldr_gym.meta import checkpoint_info

    try:
        return checkpoint_info(directory)["metadata"].get("training")
    except (ValueError, KeyError, AttributeError):
        return None


def data_file(data_path: str | Path, data: dict[str, Any]) -> Path:
    """Where the data of spec ``data`` live, given the env's shared data file ``data_path``: that
    file, or for data with designed states a sibling ``<name>-designed<N>.npz``, so that methods
    whose data differ never overwrite each other's cache."""
    path = Path(data_path)
    n = int(data.get("designed_states", 0))
    return path.with_name(f"{path.stem}-designed{n}{path.suffix or '.npz'}") if n else path


def train_for_env(
    spec: dict[str, Any], directory: str | Path, data_path: str | Path, progress: bool = False
) -> dict[str, Any]:
    """Collect (or reuse) the env's data, meta-train the learner of ``spec`` and save it in
    ``directory`` with the env, rows and spec in its metadata. Returns timings (and the data file
    used: ``data_path``, or :func:`data_file`'s sibling when the spec has designed states)."""
    import torch

    from tldr_gym.meta import make_learner

    torch.set_num_threads(1)
    data_path = data_file(data_path, spec["data"])
    t0 = time.perf_counter()
    collect_training_data(spec["data"], str(data_path))
    t_data = time.perf_counter() - t0
    tasks = load_training_data(data_path)
    learner = make_learner(spec["method"], tasks[0].x.shape[1], tasks[0].y.shape[1], spec["rank"], **spec["config"])
    learner.meta_train(tasks, progress=progress)
    learner.save(Path(directory), metadata={"env_id": spec["env_id"], "rows": spec["data"]["rows"], "training": spec})
    wall = time.perf_counter() - t0
    return {
        "env_id": spec["env_id"],
        "method": spec["method"],
        "wall_time": wall,
        "data_time": t_data,
        "data_path": str(data_path),
    }
