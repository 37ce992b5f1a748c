"""The paper's experiments: few-shot adaptation (Figures 1 and 2) and identification (Figure 3).

Each runner trains what it needs, measures, writes JSON, CSV and PNG into ``out`` together with
the configs it used, and returns the results. Every draw is seeded.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from tldr_gym.meta.base import TaskLinearLearner
from tldr_gym.meta.identify import IDENTIFY_FILES
from tldr_gym.meta.registry import (
    check_applies,
    learner_names,
    learner_preset,
    learners_for,
    make_learner,
)
from tldr_gym.meta.tasks import (
    check_system_name,
    draw_shots,
    experiment_system,
    grid_tasks,
    relative_mse,
)
from tldr_gym.meta.validation import config_to_dict
from tldr_gym.outputs import save_figure, write_json

#: TLDR overrides of the identification runs (Figure 3) on top of its system presets; the few-shot runs
#: do not use them. The acrobot's feature error is its fit error amplified some 46x along the
#: weakly excited weight direction (docs/results), so its identification refines longer: 10000
#: projected L-BFGS iterations with a 250-pair history on the normalised objective (which keeps
#: L-BFGS updating its history below a relative MSE of 1e-6), to a training MSE of about 2e-7.
IDENTIFY_PRESETS: dict[str, dict[str, Any]] = {
    "acrobot": {"lbfgs_steps": 10000, "lbfgs_history": 250, "lbfgs_normalize": True},
}


@dataclass
class FewShotConfig:
    """What ``tldr-gym fewshot`` runs."""

    system: str = "dipole"
    """closed-form system: dipole, pendulum, acrobot or arm"""
    methods: tuple[str, ...] | None = None
    """meta-learners to compare (None: every registered one that applies to the system, i.e. has a
    preset for it: :func:`~tldr_gym.meta.registry.learners_for`)"""
    shots: tuple[int, ...] = (1, 2, 3, 5, 10, 20, 50)
    """support-set sizes"""
    draws: int = 5
    """random support sets per test task and shot count (each task's figure is their median)"""
    seed: int = 0
    """seed of the data and of the support draws"""
    steps: int | None = None
    """override every method's meta-training steps, and cap TLDR's L-BFGS iterations at as many
    (None: the presets)"""
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    """per-method config overrides on top of the presets"""


def learner_config(
    system: str,
    method: str,
    overrides: dict[str, Any] | None = None,
    steps: int | None = None,
    base: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The config fields ``method`` trains with on ``system``: its preset, then ``base`` (a
    runner's own layer, such as :data:`IDENTIFY_PRESETS`), then ``steps``, then ``overrides``.

    ``steps`` sets the meta-training steps (TLDR's Adam steps) and caps the L-BFGS iterations
    (``lbfgs_steps``) at as many, so that it bounds the whole training; an ``overrides`` entry
    for ``lbfgs_steps`` wins over the cap. A method without a preset for ``system`` raises
    ``ValueError`` naming the methods that apply.
    """
    _, cfg = learner_preset(check_applies(method, check_system_name(system)), system)
    cfg.update(base or {})
    if steps is not None:
        cfg["steps"] = steps
        if "lbfgs_steps" in cfg:
            cfg["lbfgs_steps"] = min(int(cfg["lbfgs_steps"]), steps)
    cfg.update(overrides or {})
    return cfg


def default_methods(system: str) -> tuple[str, ...]:
    """The methods the experiments compare on ``system`` by default: every registered one that
    applies to it (has a preset for it), in registration order."""
    return learners_for(check_system_name(system))


def check_methods(system: str, methods: Sequence[str] | None) -> tuple[str, ...]:
    """``methods`` (None: :func:`default_methods`) checked to apply to ``system``; ``ValueError``
    naming a method that does not, the system and the methods that do."""
    system = check_system_name(system)
    if methods is None:
        return default_methods(system)
    methods = tuple(methods)
    if not methods:
        raise ValueError(
            f"methods is empty; the methods that apply to {system!r} are {', '.join(learners_for(system))}"
        )
    for m in methods:
        check_applies(m, system)
    return methods


def train_learner(
    system: str,
    method: str,
    seed: int = 0,
    progress: bool = False,
    overrides: dict[str, Any] | None = None,
    steps: int | None = None,
):
    """A learner of ``method`` meta-trained on ``system``'s training tasks; returns it and the tasks."""
    cfg = learner_config(system, method, overrides, steps)
    sys_ = experiment_system(system)
    tasks = grid_tasks(system, "train", seed=seed)
    rank, _ = learner_preset(method, system)
    learner = make_learner(method, sys_.input_dim, sys_.n_outputs, rank, **cfg)
    learner.meta_train(tasks, progress=progress)
    return learner, tasks


def system_checkpoint_identity(
    system: str, method: str, seed: int = 0, overrides: dict[str, Any] | None = None, steps: int | None = None
) -> dict[str, Any]:
    """What :func:`train_learner`'s checkpoint of these arguments is
    (:func:`~tldr_gym.meta.checkpoints.checkpoint_identity`): its method, system, seed and full
    config (a config refused by the learner raises ``ValueError`` here, before any work)."""
    sys_ = experiment_system(system)
    rank, _ = learner_preset(method, system)
    learner = make_learner(
        method, sys_.input_dim, sys_.n_outputs, rank, **learner_config(system, method, overrides, steps)
    )
    return {"method": method, "system": system, "seed": seed, "config": config_to_dict(learner.config)}


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    from tldr_gym.outputs import write_csv

    write_csv(path, list(rows[0]), ([row.get(k, "") for k in rows[0]] for row in rows))


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


#: what fewshot writes into its folder (``overwrite`` deletes these first)
FEWSHOT_FILES = ("fewshot.json", "fewshot.csv", "fewshot.png", "figure1.png", "checkpoints")
#: what identify writes into its folder (``overwrite`` deletes these first)


def run_fewshot(
    config: FewShotConfig, out: str | Path, progress: bool = False, overwrite: bool = False
) -> dict[str, Any]:
    """Relative test MSE after adaptation on ``shots`` points, per method (the paper's Figure 2).
    ``out`` holds one configuration's (``fewshot.json``'s ``fewshot_config``): a rerun of the same
    redoes it, another is refused unless ``overwrite``, which deletes :data:`FEWSHOT_FILES` first."""
    from tldr_gym.outputs import claim_record

    system = check_system_name(config.system)
    methods = check_methods(system, config.methods)
    test = grid_tasks(system, "test", seed=config.seed + 1)
    n_min = min(t.x.shape[0] for t in test)
    bad = [s for s in config.shots if not (isinstance(s, int) and not isinstance(s, bool) and 1 <= s <= n_min)]
    if bad or not config.shots:
        raise ValueError(f"shots {bad or []} are invalid; valid range is integers in [1, {n_min}]")
    if not (isinstance(config.draws, int) and config.draws >= 1):
        raise ValueError(f"draws = {config.draws!r} is invalid; valid range is integers >= 1")
    sys_ = experiment_system(system)
    for method in methods:  # every config is validated before any training starts
        make_learner(
            method,
            sys_.input_dim,
            sys_.n_outputs,
            learner_preset(method, system)[0],
            **learner_config(system, method, config.overrides.get(method), config.steps),
        )
    claim_record(
        out, "fewshot.json", "fewshot_config", config_to_dict(config), FEWSHOT_FILES, overwrite, "a fewshot run"
    )
    out = Path(out)  # created only once everything is valid: a refused run leaves nothing behind
    out.mkdir(parents=True, exist_ok=True)
    results, learners, timings, configs = [], {}, {}, {}
    for method in methods:
        t0 = time.perf_counter()
        learner, _ = train_learner(system, method, config.seed, progress, config.overrides.get(method), config.steps)
        timings[method] = time.perf_counter() - t0
        learners[method] = learner
        configs[method] = config_to_dict(learner.config)
        learner.save(out / "checkpoints" / method, metadata={"system": system})
        rng = np.random.default_rng(config.seed + 2)
        for shots in config.shots:
            per_task = []
            for task in test:
                errs = []
                for _ in range(config.draws):
                    idx = draw_shots(rng, task.x.shape[0], shots)
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", RuntimeWarning)
                        pred = learner.adapt(task.x[idx], task.y[idx]).predict(task.x)
                    errs.append(relative_mse(pred, task.y))
                per_task.append(float(np.median(errs)))
            results.append(
                {
                    "method": method,
                    "shots": int(shots),
                    "min": float(np.min(per_task)),
                    "median": float(np.median(per_task)),
                    "max": float(np.max(per_task)),
                }
            )
        if progress:
            print(f"{method}: trained in {timings[method]:.1f} s", flush=True)
    prior = {m: float(np.median([relative_mse(learners[m].prior().predict(t.x), t.y) for t in test])) for m in methods}
    payload = {
        "system": system,
        "results": results,
        "prior_median": prior,
        "rank": experiment_system(system).rank,
        "n_test_tasks": len(test),
        "train_seconds": timings,
        "fewshot_config": config_to_dict(dataclasses.replace(config, methods=methods)),
        "learner_configs": configs,
        "metric": "relative test MSE: MSE over the test grid / mean squared target; min, median, max "
        "over test tasks of each task's median over draws",
    }
    write_json(out / "fewshot.json", payload, indent=2)
    _write_csv(out / "fewshot.csv", results)
    plot_fewshot(payload, out / "fewshot.png")
    if system == "dipole" and "tldr" in learners and "maml" in learners:
        plot_dipole(learners["tldr"], learners["maml"], test, out / "figure1.png", seed=config.seed)
    return payload


def method_color(method: str) -> str:
    """A fixed colour per method: tab10 in registry order (unregistered names after them)."""
    names = list(learner_names())
    i = names.index(method) if method in names else len(names) + sum(map(ord, method))
    return f"C{i % 10}"


def plot_fewshot(payload: dict[str, Any], path: Path) -> None:
    """Write :func:`fewshot_figure` to ``path``."""
    plt = _plt()
    fig = fewshot_figure(payload)
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def fewshot_figure(payload: dict[str, Any]):
    """Median relative test MSE against shots per method, the band spanning the test tasks
    (log axes, the shot axis ticked at the shot counts); returns the Figure."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from matplotlib.ticker import FixedLocator, NullLocator, ScalarFormatter

    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    shots = sorted({r["shots"] for r in payload["results"]})
    handles = []
    for method in dict.fromkeys(r["method"] for r in payload["results"]):
        rows = [r for r in payload["results"] if r["method"] == method]
        s = [r["shots"] for r in rows]
        color = method_color(method)
        handles += ax.plot(s, [r["median"] for r in rows], marker="o", color=color, label=method.upper())
        ax.fill_between(s, [r["min"] for r in rows], [r["max"] for r in rows], color=color, alpha=0.2, lw=0)
    r = payload["rank"]
    ax.axvline(r, color="gray", ls=":", lw=1)
    ax.set(
        xscale="log",
        yscale="log",
        xlabel="shots",
        ylabel="relative test MSE",
        title=f"{payload['system']}: few-shot adaptation (r = {r})",
    )
    ax.xaxis.set_major_locator(FixedLocator(shots))
    ax.xaxis.set_major_formatter(ScalarFormatter())
    ax.xaxis.set_minor_locator(NullLocator())
    handles += [
        Patch(color="gray", alpha=0.3, label="min-max over test tasks"),
        Line2D([], [], color="gray", ls=":", lw=1, label=f"r = {r}"),
    ]
    ax.legend(handles=handles, fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return fig


def _field(predict, x: np.ndarray, h: float = 1e-4) -> np.ndarray:
    """``E = -grad f`` by central differences of a scalar predictor."""
    grads = []
    for j in range(x.shape[1]):
        e = np.zeros(x.shape[1])
        e[j] = h
        grads.append((predict(x + e)[:, 0] - predict(x - e)[:, 0]) / (2 * h))
    return -np.stack(grads, axis=-1)


def plot_dipole(tldr, maml, test, path: Path, seed: int = 0, n_shots: int = 2, task_ids=(0, 3)) -> None:
    """The paper's Figure 1: two-shot adapted potential and field, TLDR against MAML."""
    from tldr_gym.physics import Dipole

    plt = _plt()
    system = Dipole()
    rng = np.random.default_rng(seed + 3)
    n = 25
    g1, g2 = np.meshgrid(np.linspace(-1.1, 1.1, n), np.linspace(0.2, 1.1, n), indexing="ij")
    xg = np.stack([g1.ravel(), g2.ravel()], -1)
    fig, axes = plt.subplots(len(task_ids), 3, figsize=(12, 3.6 * len(task_ids)), squeeze=False)
    for row, t in enumerate(task_ids):
        task = test[t]
        idx = draw_shots(rng, task.x.shape[0], n_shots)
        preds = {
            "truth": lambda x, p=task.params: system.targets(p, x),
            "TLDR": tldr.adapt(task.x[idx], task.y[idx]).predict,
            "MAML": maml.adapt(task.x[idx], task.y[idx]).predict,
        }
        truth = preds["truth"](xg)[:, 0]
        levels = np.linspace(truth.min(), truth.max(), 15)
        for col, (label, f) in enumerate(preds.items()):
            ax = axes[row, col]
            pot = f(xg)[:, 0]
            ax.contourf(g1, g2, pot.reshape(n, n), levels=levels, cmap="viridis", extend="both")
            E = _field(f, xg)
            ax.quiver(xg[::2, 0], xg[::2, 1], E[::2, 0], E[::2, 1], color="white", scale=60, width=0.003)
            ax.scatter(task.x[idx, 0], task.x[idx, 1], c="red", s=40, marker="x", label="shots")
            err = relative_mse(f(task.x), task.y)
            title = f"{label}" + ("" if label == "truth" else f", rel. MSE {err:.1e}")
            p = task.params
            ax.set_title(f"U={p.U:g}, p={p.p:g}: {title}", fontsize=9)
            ax.set_xlabel("x1")
            ax.set_ylabel("x2")
    fig.suptitle(f"Dipole potential and field after {n_shots} shots (red crosses)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


@dataclass
class IdentifyConfig:
    """What ``tldr-gym identify`` runs."""

    system: str = "dipole"
    """closed-form system: dipole, pendulum, acrobot or arm"""
    seed: int = 0
    """seed of the data"""
    every: int = 250
    """evaluate the identification errors every this many training steps"""
    shots: int = 10
    """shots per test task when identifying new tasks' weights"""
    steps: int | None = None
    """override TLDR's Adam steps and cap its L-BFGS iterations at as many (None: the preset)"""
    overrides: dict[str, Any] = field(default_factory=dict)
    """TLDR config overrides on top of its system preset (then ``IDENTIFY_PRESETS``)"""
    known_tasks: tuple[int | str, ...] = ("r", "all")
    """how many training tasks' true weights fit P, each reported: "r" (the paper's s = r), "all"
    or a count >= r; the first is the headline. The s tasks are drawn with ``seed``
    (:func:`tldr_gym.meta.identify.choose_known_tasks`)"""


def _known_label(known: int | str) -> str:
    return str(known)


def run_identify(
    config: IdentifyConfig, out: str | Path, progress: bool = False, overwrite: bool = False
) -> dict[str, Any]:
    """Feature and parameter identification errors across training (the paper's Figure 3), with
    ``P`` fitted from each of ``config.known_tasks`` (s = r, the paper's setting, and all nine).
    ``out`` holds one configuration's (``identification.json``'s ``identify_config``): a rerun of the
    same redoes it, another is refused unless ``overwrite`` (deletes :data:`IDENTIFY_FILES` first)."""
    from tldr_gym.meta.identify import (
        identify,
        identify_task,
        known_task_count,
        physical_parameters,
        relative_error,
    )
    from tldr_gym.outputs import claim_record

    system_name = check_system_name(config.system)
    system = experiment_system(system_name)
    for name in ("shots", "every"):
        value = getattr(config, name)
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
            raise ValueError(f"{name} = {value!r} is invalid; valid range is integers >= 1")
    train = grid_tasks(system_name, "train", seed=config.seed)
    known_settings = tuple(config.known_tasks)
    if not known_settings:
        raise ValueError("known_tasks is empty; give at least one of 'r', 'all' or a count >= r")
    for known in known_settings:
        known_task_count(known, len(train), system.rank)  # refuse before any training
    labels = [_known_label(k) for k in known_settings]
    wanted = config_to_dict(config)
    claim_record(out, "identification.json", "identify_config", wanted, IDENTIFY_FILES, overwrite, "an identify run")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    test = grid_tasks(system_name, "test", seed=config.seed + 1)
    x_eval = np.concatenate([t.x for t in train])  # the training grid (inputs of all training tasks)
    x_test = np.concatenate([t.x for t in test])
    curve: list[dict[str, float]] = []

    def identify_all(learner, x):
        return {
            label: identify(learner, system, train, x, known, seed=config.seed)
            for label, known in zip(labels, known_settings)
        }

    def callback(step, learner):
        row: dict[str, float] = {"step": int(step)}
        for i, (label, ident) in enumerate(identify_all(learner, x_eval).items()):
            if i == 0:
                row["feature_error"], row["parameter_error"] = ident.feature_error, ident.parameter_error
            row[f"feature_error_s_{label}"] = ident.feature_error
            row[f"parameter_error_s_{label}"] = ident.parameter_error
        curve.append(row)

    cfg = learner_config(system_name, "tldr", config.overrides, config.steps, base=IDENTIFY_PRESETS.get(system_name))
    learner = make_learner("tldr", system.input_dim, system.n_outputs, learner_preset("tldr", system_name)[0], **cfg)
    assert isinstance(learner, TaskLinearLearner)  # a TLDR
    t0 = time.perf_counter()
    learner.meta_train(train, progress=progress, callback=callback, callback_every=config.every)
    seconds = time.perf_counter() - t0
    learner.save(out / "checkpoints" / "tldr", metadata={"system": system_name})
    idents = identify_all(learner, x_eval)
    on_test_inputs = identify_all(learner, x_test)
    by_known: dict[str, dict[str, Any]] = {}
    test_rows_by_known: dict[str, list[dict[str, Any]]] = {}
    for label, ident in idents.items():
        rng = np.random.default_rng(config.seed + 2)  # the same shots for every setting
        rows = []
        for task in test:
            idx = draw_shots(rng, task.x.shape[0], config.shots)
            w_hat = identify_task(learner, ident, task.x[idx], task.y[idx])
            assert task.true_weights is not None  # grid tasks know their true weights
            rows.append(
                {
                    "true": physical_parameters(system, task.true_weights),
                    "identified": physical_parameters(system, w_hat),
                    "relative_error": relative_error(w_hat, task.true_weights),
                }
            )
        test_rows_by_known[label] = rows
        by_known[label] = {
            "known_tasks": ident.n_known,
            "known": list(ident.known),
            "feature_error": ident.feature_error,
            "feature_error_test_inputs": on_test_inputs[label].feature_error,
            "feature_error_per_feature": dict(zip(system.weight_names, ident.feature_error_per_feature)),
            "parameter_error": ident.parameter_error,
            "parameter_error_unknown": ident.parameter_error_unknown,
            "test_parameter_error_median": float(np.median([r["relative_error"] for r in rows])),
            "P": ident.P.tolist(),
            "condition_number": ident.condition_number,
        }
    head = labels[0]
    ident = idents[head]
    # diagnostics: how strongly the training tasks excite each direction of the weights (the
    # feature error along a direction with a small singular value of W* is the fit error
    # amplified by about s_max / s)
    W_star = np.stack([cast(np.ndarray, t.true_weights) for t in train])  # grid tasks know them
    _, sv, weak = np.linalg.svd(W_star)
    payload = {
        "system": system_name,
        "rank": system.rank,
        "known_tasks": head,
        "known": list(ident.known),
        "feature_error_per_feature": by_known[head]["feature_error_per_feature"],
        "true_weight_singular_values": sv.tolist(),
        "weakest_weight_direction": weak[-1].tolist(),
        "final_train_relative_mse": learner.history[-1]["relative_mse"],
        "weight_names": list(system.weight_names),
        "feature_error": ident.feature_error,
        "feature_error_test_inputs": by_known[head]["feature_error_test_inputs"],
        "parameter_error": ident.parameter_error,
        "parameter_error_unknown": ident.parameter_error_unknown,
        "test_parameter_error_median": by_known[head]["test_parameter_error_median"],
        "P": ident.P.tolist(),
        "condition_number": ident.condition_number,
        "by_known_tasks": by_known,
        "curve": curve,
        "test_tasks": test_rows_by_known[head],
        "train_seconds": seconds,
        "identify_config": config_to_dict(config),
        "learner_config": config_to_dict(learner.config),
        "definitions": {
            "known_tasks": "s, the training tasks whose true weights fit P (drawn with the seed; "
            "'r': s = r, the paper's setting); the top-level figures are those of the first setting, "
            "by_known_tasks holds every setting",
            "feature_error": "|V(x) P^-1 - V*(x)|_F / |V*(x)|_F over the training grid",
            "feature_error_test_inputs": "the same over the test tasks' inputs (extrapolation for the dipole)",
            "parameter_error": "|W P^T - W*|_F / |W*|_F over all the training tasks (known or not)",
            "parameter_error_unknown": "the same over the training tasks not used to fit P (None: s = all)",
            "test_parameter_error_median": "median over test tasks of |P w - w*| / |w*|, "
            f"w adapted from {config.shots} shots",
        },
    }
    write_json(out / "identification.json", payload, indent=2)
    _write_csv(out / "identification.csv", curve)
    plot_identification(payload, out / "identification.png")
    return payload


def plot_identification(payload: dict[str, Any], path: Path) -> None:
    plt = _plt()
    steps = [c["step"] for c in payload["curve"]]
    fig, ax = plt.subplots(figsize=(5.5, 4))
    labels = list(payload.get("by_known_tasks", {})) or [None]
    for i, label in enumerate(labels):
        suffix = "" if label is None else f"_s_{label}"
        s = "" if label is None else f", s = {label} ({payload['by_known_tasks'][label]['known_tasks']})"
        ls = "-" if i == 0 else "--"
        ax.plot(
            steps, [c[f"feature_error{suffix}"] for c in payload["curve"]], ls, color="C0", label=f"feature error{s}"
        )
        ax.plot(
            steps,
            [c[f"parameter_error{suffix}"] for c in payload["curve"]],
            ls,
            color="C1",
            label=f"parameter error{s}",
        )
    adam = payload["learner_config"]["steps"]
    if payload["learner_config"].get("lbfgs_steps", 0):
        ax.axvline(adam, color="gray", ls=":", lw=1, label="Adam -> L-BFGS")
    ax.set(
        yscale="log",
        xlabel="training step",
        ylabel="relative error",
        title=f"{payload['system']}: identification (r = {payload['rank']})",
    )
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def summary_lines(fewshot: dict[str, Any] | None = None, ident: dict[str, Any] | None = None) -> list[str]:
    lines = []
    if fewshot is not None:
        lines.append(f"{fewshot['system']}: median relative test MSE (r = {fewshot['rank']})")
        shots = sorted({r["shots"] for r in fewshot["results"]})
        methods = list(dict.fromkeys(r["method"] for r in fewshot["results"]))
        width = max(6, *(len(m) for m in methods))
        lines.append(f"  {'method':<{width}} " + " ".join(f"{s:>9d}" for s in shots))
        for m in methods:
            vals = {r["shots"]: r["median"] for r in fewshot["results"] if r["method"] == m}
            lines.append(f"  {m:<{width}} " + " ".join(f"{vals[s]:9.2e}" for s in shots))
    if ident is not None:
        settings = ident.get("by_known_tasks") or {"all": ident}
        for label, row in settings.items():
            s = row.get("known_tasks", "all")
            lines.append(
                f"{ident['system']} (P from s = {label}: {s} known tasks): feature error {row['feature_error']:.2e}, "
                f"parameter error {row['parameter_error']:.2e}, test-task parameter error "
                f"{row['test_parameter_error_median']:.2e}"
            )
    return lines


#: ``tldr-gym paper --quick``: every figure on a tiny budget (the meta-training steps, which also cap
#: the L-BFGS iterations; the shot counts; one support draw; the identification curve's spacing).
#: A smoke test of the pipeline, not results: about a minute for both systems on one thread.
QUICK_PAPER: dict[str, Any] = {"steps": 40, "shots": (1, 2, 3, 5, 10), "draws": 1, "every": 20}
QUICK_PAPER_NOTE = (
    "--quick: tiny training budgets, a smoke test of the pipeline; the figures and errors are not results."
)


def reproduce_paper(
    out: str | Path = "runs/paper",
    systems: Sequence[str] = ("dipole", "acrobot"),
    seed: int = 0,
    progress: bool = False,
    steps: int | None = None,
    quick: bool = False,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Figures 1-3 for ``systems``: ``out/<system>/fewshot.*`` (and ``figure1.png`` for the
    dipole) and ``out/<system>/identification.*``, plus ``out/summary.json`` and ``summary.md``.

    The few-shot runs compare every method that applies to the system (:func:`default_methods`).
    ``steps`` overrides every method's meta-training steps and caps the L-BFGS iterations at as
    many (None: the presets); ``quick`` runs :data:`QUICK_PAPER`'s tiny budget (``steps``, when
    given, still wins). Each system's folder is checked as fewshot's and identify's are;
    ``overwrite`` first deletes the fewshot and identify results of every system's folder (any
    system: none of another run is left beside this one's summary) and the summary, nothing else
    in ``out``."""
    from tldr_gym.outputs import clear, write_text
    from tldr_gym.physics import SYSTEM_NAMES

    systems = tuple(check_system_name(s) for s in systems)
    if not systems:
        raise ValueError("systems is empty; valid systems are " + ", ".join(SYSTEM_NAMES))
    if steps is not None and not (isinstance(steps, int) and not isinstance(steps, bool) and steps >= 1):
        raise ValueError(f"steps = {steps!r} is invalid; valid range is integers >= 1")
    budget = dict(QUICK_PAPER) if quick else {}
    if steps is not None:
        budget["steps"] = steps
    few_budget = {k: budget[k] for k in ("steps", "shots", "draws") if k in budget}
    ident_budget = {k: budget[k] for k in ("steps", "every") if k in budget}
    out = Path(out)
    if overwrite:
        clear(out, ("summary.json", "summary.md"))
        for name in SYSTEM_NAMES:
            clear(out / name, (*FEWSHOT_FILES, *IDENTIFY_FILES))
    summary: dict[str, Any] = {}
    lines = [QUICK_PAPER_NOTE, ""] if quick else []
    for system in systems:
        t0 = time.perf_counter()
        few = run_fewshot(FewShotConfig(system=system, seed=seed, **few_budget), out / system, progress)
        ident = run_identify(IdentifyConfig(system=system, seed=seed, **ident_budget), out / system, progress)
        r = few["rank"]
        at_r = {row["method"]: row["median"] for row in few["results"] if row["shots"] == r}
        summary[system] = {
            "rank": r,
            "median_at_r_shots": at_r,
            "feature_error": ident["feature_error"],
            "parameter_error": ident["parameter_error"],
            "test_parameter_error_median": ident["test_parameter_error_median"],
            "known_tasks": ident["known_tasks"],
            "identification_by_known_tasks": {
                label: {
                    key: row[key]
                    for key in ("known_tasks", "feature_error", "parameter_error", "test_parameter_error_median")
                }
                for label, row in ident["by_known_tasks"].items()
            },
            "seconds": time.perf_counter() - t0,
            "quick": quick,
            "steps": budget.get("steps"),
        }
        lines += summary_lines(few, ident)
        if progress:
            print("\n".join(summary_lines(few, ident)), flush=True)
    write_json(out / "summary.json", summary, indent=2)
    write_text(out / "summary.md", "```\n" + "\n".join(lines) + "\n```\n")
    return summary
