"""Physical identification on the envs' models (the paper's Section 4 on the benchmark's models).

``tldr-gym identify --env ID [--method M] [--checkpoint DIR] --known-tasks r all --out DIR``:

1. load a task-linear model of the env (default: the shipped checkpoint of ``M``,
   :mod:`tldr_gym.pretrained`) and regenerate its training tasks from the data spec its
   checkpoint records (``metadata["training"]["data"]``), with their true weights;
2. fit ``P`` from ``s`` known training tasks' true weights (:func:`tldr_gym.meta.identify.identify`;
   ``s = r`` drawn ``draws`` times with seeds ``seed, seed + 1, ...``, and all of them); a model
   wider than the true rank (the chains' models learn k = 2r features) is first reduced to its
   ``r`` principal directions, and with every task known the unreduced ``(r, k)`` map is reported too;
3. measure on held-out test tasks (fresh parameter draws from the training ranges, which the
   test split shares, collected the same way as the training data with another seed): the
   feature error ``|V_r P^-1 - V*| / |V*|`` on their inputs, and, with ``w`` adapted from
   ``shots`` of each task's transitions, the physical weights ``P w`` read back as named
   parameters (:func:`tldr_gym.meta.identify.physical_parameters`: the chains' base parameters
   ``th1..th5``, the damping ``b1, b2`` and ``length1 = th3 / th5``; the pendulum's inertia about the
   pivot, ``m g l_c``, ``m l_c`` and damping) against the same quantities computed from the
   task's ``info["params"]`` (:func:`reference_parameters`).

Writes ``identification.json`` (everything, with the config), ``identification.csv`` (one row
per setting and parameter) and ``identification.png``.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tldr_gym.meta.base import TaskData, TaskLinearLearner
from tldr_gym.physics import TaskLinearSystem

#: the identification target of issue 12: relative error of the base parameters from s = r tasks
TARGET_RELATIVE_ERROR = 1e-2
#: weights that are not counted as base parameters in the target (viscous damping)
DAMPING_NAMES = ("b1", "b2", "damping")


@dataclass
class EnvIdentifyConfig:
    """What ``tldr-gym identify --env`` runs."""

    env_id: str = "tldr_gym/TwoLinkArm-v0"
    """the env whose model is identified"""
    method: str = "tldr"
    """a task-linear learner (its shipped checkpoint unless ``checkpoint`` is given)"""
    checkpoint: str | None = None
    """a checkpoint directory of ``method`` trained for ``env_id`` (None: the shipped one)"""
    known_tasks: tuple[int | str, ...] = ("r", "all")
    """settings of s, the known training tasks fitting P: "r" (the paper's s = r), "all" or a count"""
    draws: int = 20
    """draws of the known tasks for every s below all (seeds seed, seed + 1, ...)"""
    seed: int = 0
    """seed of the known-task draws, the test tasks and their shots"""
    test_tasks: int = 20
    """held-out tasks the parameters are read back on"""
    shots: int = 100
    """transitions of a test task its weights are adapted from"""
    unreduced: bool = True
    """with every task known, also report the unreduced (r, k) map of a model wider than r"""


def task_linear_methods() -> tuple[str, ...]:
    """The registered learners with task-linear models (the ones identification applies to)."""
    from tldr_gym.meta.registry import get_learner, learner_names

    return tuple(n for n in learner_names() if issubclass(get_learner(n).learner_cls, TaskLinearLearner))


def check_config(config: EnvIdentifyConfig) -> str:
    """Refuse a bad config before any work (unknown env or method, bad counts); returns the full env id."""
    from tldr_gym.envs import env_ids, env_spec
    from tldr_gym.meta.identify import known_task_count
    from tldr_gym.meta.registry import check_method

    env_id = config.env_id if "/" in config.env_id else f"tldr_gym/{config.env_id}"
    if env_id not in env_ids():
        env_spec(config.env_id)  # raises, listing the valid ids
    check_method(config.method)
    valid = task_linear_methods()
    if config.method not in valid:
        raise ValueError(
            f"method {config.method!r} has no task-linear model to identify; valid methods are {', '.join(valid)}"
        )
    for name in ("draws", "test_tasks", "shots"):
        value = getattr(config, name)
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
            raise ValueError(f"{name} = {value!r} is invalid; valid range is integers >= 1")
    if not config.known_tasks:
        raise ValueError("known_tasks is empty; give at least one of 'r', 'all' or a count >= r")
    rank = env_spec(env_id).rank
    for known in config.known_tasks:
        known_task_count(known, 10**9, rank)  # the count of training tasks is checked once they are known
    return env_id


def load_model(
    env_id: str, method: str, checkpoint: str | Path | None = None
) -> tuple[TaskLinearLearner, dict[str, Any], Path]:
    """The task-linear model of ``env_id`` (``checkpoint``, or the shipped one of ``method``), the
    metadata its checkpoint records, and its directory."""
    from tldr_gym import pretrained
    from tldr_gym.meta import checkpoint_info, load

    directory = pretrained.path(env_id, method) if checkpoint is None else Path(checkpoint)
    learner = load(directory, method=method, env_id=env_id)
    if not isinstance(learner, TaskLinearLearner):
        raise ValueError(f"the {method} model is not task-linear; valid methods are {', '.join(task_linear_methods())}")
    return learner, dict(checkpoint_info(directory)["metadata"]), directory


def model_tasks(
    env_id: str,
    data_spec: dict[str, Any],
    n_test: int,
    seed: int = 0,
    data_path: str | Path | None = None,
) -> tuple[list[TaskData], list[TaskData]]:
    """A model's training tasks, regenerated from ``data_spec`` (what its checkpoint records in
    ``metadata["training"]["data"]``; cached in ``data_path``, a temporary file if None), and
    ``n_test`` held-out tasks collected the same way with another seed, with their physical
    parameters."""
    from tldr_gym.training.transitions import closed_loop_tasks, collect_training_data, env_tasks, load_training_data

    spec = data_spec
    if spec["env_id"] != env_id:
        raise ValueError(f"the model was trained on {spec['env_id']!r}, asked to identify it on {env_id!r}")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(data_path) if data_path is not None else Path(tmp) / "training_data.npz"
        collect_training_data(spec, str(path))
        train = load_training_data(path)
    test_seed = int(spec["seed"]) + 1_000_003 + int(seed)  # another stream than the training draws
    if spec["source"] == "closed_loop":
        test = closed_loop_tasks(
            env_id,
            n_test,
            spec["steps_per_task"],
            test_seed,
            spec["perturbation"],
            spec.get("off_manifold", 0.0),
            spec["bandwidth"],
            spec.get("friction"),
        )
    else:
        test = env_tasks(env_id, n_test, spec["steps_per_task"], test_seed, split="test", rows=spec["rows"])
    k = spec["subsample"]
    test = [TaskData(t.x[::k], t.y[::k], t.true_weights, t.params) for t in test]
    return train, test


def reference_parameters(system: TaskLinearSystem, params: Any) -> dict[str, float]:
    """The quantities :func:`~tldr_gym.meta.identify.physical_parameters` names, computed from a
    task's physical parameters (``info["params"]``) directly: the weights from the physics, the
    derived lengths and moments from the fields."""
    from tldr_gym.meta.identify import physical_parameters

    out = physical_parameters(system, np.asarray(system.weights(params), np.float64))
    if "length1" in out:
        out["length1"] = float(params.length1)
    if "mass_times_com" in out:
        out["mass_times_com"] = float(params.mass * params.com)
    return out


def _setting_label(known: int | str, reduce: bool) -> str:
    return str(known) if reduce else f"{known}_unreduced"


def identify_env(
    learner,
    system: TaskLinearSystem,
    train: Sequence[TaskData],
    test: Sequence[TaskData],
    known_tasks: Sequence[int | str] = ("r", "all"),
    draws: int = 20,
    seed: int = 0,
    shots: int = 100,
    unreduced: bool = True,
) -> dict[str, Any]:
    """Identification of ``learner`` on ``system`` (see the module docstring), no files written.

    ``train[t]`` must be the task of ``learner.train_weights[t]``; ``test`` tasks carry their
    physical parameters (or at least their true weights). Returns the per-setting results.
    """
    from tldr_gym.meta.identify import identify, known_task_count, physical_parameters, relative_error
    from tldr_gym.meta.tasks import draw_shots

    r, k = system.rank, int(np.asarray(learner.train_weights).shape[1])
    settings: list[tuple[int | str, bool]] = [(kt, True) for kt in known_tasks]
    for kt in known_tasks:
        known_task_count(kt, len(train), r)
    if unreduced and k > r and len(train) >= k:
        settings.append(("all", False))
    x_train = np.concatenate([t.x for t in train])
    x_test = np.concatenate([t.x for t in test])
    refs = [
        reference_parameters(system, t.params)
        if t.params is not None
        else physical_parameters(system, np.asarray(t.true_weights))
        for t in test
    ]
    names = list(refs[0])
    base_names = [n for n in system.weight_names if n not in DAMPING_NAMES]
    # every setting and draw adapts on the same shots
    rng = np.random.default_rng(seed + 2)
    shot_idx = [draw_shots(rng, t.x.shape[0], min(shots, t.x.shape[0])) for t in test]
    predictors = [learner.adapt(t.x[i], t.y[i]) for t, i in zip(test, shot_idx)]
    adapted = [np.asarray(pred.weights, np.float64) for pred in predictors]
    fit = [float(np.mean((pred.predict(t.x) - t.y) ** 2) / np.mean(t.y**2)) for pred, t in zip(predictors, test)]
    results: dict[str, Any] = {}
    for known, reduce in settings:
        s = known_task_count(known, len(train), r)
        n_draws = 1 if s == len(train) else draws
        per_draw = []
        for d in range(n_draws):
            ident = identify(learner, system, train, x_test, known, seed=seed + d, reduce=reduce, x_train=x_train)
            rows: list[dict[str, Any]] = []
            for t, w, ref in zip(test, adapted, refs):
                est = physical_parameters(system, ident.physical_weights(w))
                rows.append(
                    {
                        "true": ref,
                        "identified": est,
                        "relative_error": {n: abs(est[n] - ref[n]) / max(abs(ref[n]), 1e-300) for n in names},
                        "weight_error": relative_error(ident.physical_weights(w), np.asarray(t.true_weights)),
                    }
                )
            per_param = {n: float(np.median([row["relative_error"][n] for row in rows])) for n in names}
            per_draw.append(
                {
                    "seed": seed + d,
                    "known": list(ident.known),
                    "feature_error": ident.feature_error,
                    "feature_error_per_feature": dict(zip(system.weight_names, ident.feature_error_per_feature)),
                    "parameter_error_train_unknown": ident.parameter_error_unknown,
                    "parameter_error_train": ident.parameter_error,
                    "test_weight_error_median": float(np.median([row["weight_error"] for row in rows])),
                    "test_relative_error_median": per_param,
                    "base_parameter_error_max": max(per_param[n] for n in base_names),
                    "condition_number": ident.condition_number,
                    "P": ident.P.tolist(),
                    "test_tasks": rows if d == 0 else None,
                }
            )

        def med(key: str, rows: list[dict[str, Any]] = per_draw) -> dict[str, float | None]:
            vals = [row[key] for row in rows if row[key] is not None]
            if not vals:
                return {"median": None, "min": None, "max": None}
            return {"median": float(np.median(vals)), "min": float(np.min(vals)), "max": float(np.max(vals))}

        results[_setting_label(known, reduce)] = {
            "known_tasks": s,
            "reduced_to_r": bool(reduce and k > r),
            "draws": n_draws,
            "feature_error": med("feature_error"),
            "feature_error_per_feature": {
                n: float(np.median([row["feature_error_per_feature"][n] for row in per_draw]))
                for n in system.weight_names
            },
            "parameter_error_train_unknown": med("parameter_error_train_unknown"),
            "test_weight_error_median": med("test_weight_error_median"),
            "base_parameter_error_max": med("base_parameter_error_max"),
            "test_relative_error_median": {
                n: {
                    "median": float(np.median([row["test_relative_error_median"][n] for row in per_draw])),
                    "worst_draw": float(np.max([row["test_relative_error_median"][n] for row in per_draw])),
                    "best_draw": float(np.min([row["test_relative_error_median"][n] for row in per_draw])),
                }
                for n in names
            },
            "per_draw": per_draw,
        }
    head = _setting_label(known_tasks[0], True)
    headline = results[head]["base_parameter_error_max"]["median"]
    return {
        "rank": r,
        "learned_rank": k,
        "train_tasks": len(train),
        "weight_names": list(system.weight_names),
        "parameter_names": names,
        "base_parameter_names": base_names,
        "test_relative_mse_after_adaptation_median": float(np.median(fit)),
        "settings": results,
        "target": {
            "relative_error": TARGET_RELATIVE_ERROR,
            "setting": head,
            "measured": headline,
            "met": bool(headline <= TARGET_RELATIVE_ERROR),
            "definition": "the largest, over the base parameters (the weights without damping), of the median "
            "over held-out test tasks of |estimate - truth| / |truth|; median over the known-task draws",
        },
    }


def run_env_identify(
    config: EnvIdentifyConfig,
    out: str | Path,
    data_path: str | Path | None = None,
    progress: bool = False,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Load, collect, identify and write ``identification.json``/``.csv``/``.png`` into ``out``.
    ``out`` holds one configuration's (``identification.json``'s ``config``): the same is redone,
    another refused unless ``overwrite``, which deletes the three files first."""
    from tldr_gym.envs import env_spec
    from tldr_gym.meta.identify import IDENTIFY_FILES
    from tldr_gym.outputs import claim_record

    env_id = check_config(config)
    claim_record(out, "identification.json", "config", asdict(config), IDENTIFY_FILES, overwrite, "an identify run")
    t0 = time.perf_counter()
    from tldr_gym.training.learners import training_spec

    learner, metadata, directory = load_model(env_id, config.method, config.checkpoint)
    training = metadata.get("training")
    spec = dict(training["data"]) if isinstance(training, dict) else training_spec(env_id, config.method)["data"]
    if progress:
        print(f"{env_id}/{config.method}: collecting the training and test tasks", flush=True)
    train, test = model_tasks(env_id, spec, config.test_tasks, config.seed, data_path)
    system = env_spec(env_id).system
    t1 = time.perf_counter()
    payload = identify_env(
        learner,
        system,
        train,
        test,
        config.known_tasks,
        config.draws,
        config.seed,
        config.shots,
        config.unreduced,
    )
    payload = {
        "env_id": env_id,
        "method": config.method,
        "checkpoint": config.checkpoint or f"shipped: tldr_gym/pretrained/{directory.parent.name}/{directory.name}",
        **payload,
        "seconds": {"data": t1 - t0, "identification": time.perf_counter() - t1},
        "config": asdict(config),
        "data_spec": spec,
        "definitions": {
            "known_tasks": "s, training tasks whose true weights fit P; s < all drawn without replacement "
            "with seeds seed .. seed + draws - 1; figures are medians over the draws (min and max beside)",
            "reduced_to_r": "the learned k > r features reduced to their r principal directions before P "
            "is fitted (P square); the _unreduced setting fits the (r, k) map from all tasks",
            "feature_error": "|V_r(x) P^-1 - V*(x)|_F / |V*(x)|_F over the held-out tasks' inputs",
            "parameter_error_train_unknown": "|C P^T - W*|_F / |W*|_F over the training tasks not used for P",
            "test_relative_error_median": "per parameter, median over the held-out tasks of "
            f"|estimate - truth| / |truth|, the weights adapted from {config.shots} transitions; the "
            "truth computed from the task's info['params']",
            "test_weight_error_median": "median over the held-out tasks of |P w - w*| / |w*|",
        },
    }
    from tldr_gym.outputs import write_json

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "identification.json", payload, default=_json_default)
    _write_csv(payload, out / "identification.csv")
    plot_env_identification(payload, out / "identification.png")
    return payload


def _json_default(value: Any) -> Any:
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {value!r}")


def _write_csv(payload: dict[str, Any], path: Path) -> None:
    from tldr_gym.outputs import write_csv

    rows = []
    for label, res in payload["settings"].items():
        for name, v in res["test_relative_error_median"].items():
            rows.append([label, res["known_tasks"], res["draws"], name, v["median"], v["best_draw"], v["worst_draw"]])
        fe = res["feature_error"]
        rows.append([label, res["known_tasks"], res["draws"], "feature_error", fe["median"], fe["min"], fe["max"]])
    header = ["setting", "known_tasks", "draws", "parameter", "median_relative_error", "best_draw", "worst_draw"]
    write_csv(path, header, rows)


def plot_env_identification(payload: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = payload["parameter_names"]
    settings = payload["settings"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [3, 2]})
    width = 0.8 / max(len(settings), 1)
    x = np.arange(len(names))
    for i, (label, res) in enumerate(settings.items()):
        med = [res["test_relative_error_median"][n]["median"] for n in names]
        lo = [m - res["test_relative_error_median"][n]["best_draw"] for n, m in zip(names, med)]
        hi = [res["test_relative_error_median"][n]["worst_draw"] - m for n, m in zip(names, med)]
        axes[0].bar(
            x + i * width, med, width, yerr=[lo, hi], capsize=2, label=f"s = {label} ({res['known_tasks']} tasks)"
        )
        fx = np.arange(len(payload["weight_names"]))
        axes[1].bar(fx + i * width, [res["feature_error_per_feature"][n] for n in payload["weight_names"]], width)
    axes[0].axhline(payload["target"]["relative_error"], color="k", ls=":", lw=1, label="target 1e-2")
    axes[0].set_xticks(x + 0.4 - width / 2, names, rotation=30)
    axes[0].set(yscale="log", ylabel="median relative error (held-out tasks)", title="read-back parameters")
    axes[0].legend(fontsize=8)
    axes[1].set_xticks(np.arange(len(payload["weight_names"])) + 0.4 - width / 2, payload["weight_names"], rotation=30)
    axes[1].set(yscale="log", ylabel="relative error", title="estimated features V P^-1 vs V*")
    for ax in axes:
        ax.grid(alpha=0.3, which="both", axis="y")
    fig.suptitle(
        f"{payload['env_id']} / {payload['method']}: identification (r = {payload['rank']}, "
        f"learned k = {payload['learned_rank']}; bars: median over known-task draws, whiskers best/worst draw)",
        fontsize=9,
    )
    fig.tight_layout()
    from tldr_gym.outputs import save_figure

    save_figure(fig, path, dpi=110)
    plt.close(fig)
