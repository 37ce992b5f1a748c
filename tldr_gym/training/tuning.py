"""``tldr-gym tune``: one hyper-parameter search protocol for every learned method, built on Optuna.

Every learner (TLDR, MAML, ANIL, CoDA) gets the same number of trials over its declared search
space (:func:`search_space`), and every trial is scored the same way:

1. train the learner with the trial's config on the env's meta-training data, the benchmark's
   (:func:`~tldr_gym.training.learners.training_spec`'s data spec, collected once per search
   into ``DIR/training_data.npz`` and reused by every trial);
2. run it closed loop (computed torque or PFL, adapted online after K = r shots, exactly as
   ``tldr-gym evaluate`` runs it) on a few validation episodes, and score the trial by the
   median of their steady tracking RMSE (the second half of each episode,
   :func:`~tldr_gym.evaluation.metrics.episode_metrics`);
3. run the learner's unadapted prior (``learner.prior()`` as a fixed model) on the same episodes,
   so the log says whether adapting helps.

The validation episodes are drawn like the training split (split ``"train"``, the same
references) with their own seeds, ``VALIDATION_SEED + i`` (:func:`validation_seeds`): never a test
or ood episode (those are ``100_000 + i`` and ``200_000 + i``, see
:data:`~tldr_gym.evaluation.harness.SPLIT_SEEDS`, for fewer than :data:`MAX_EPISODES` of each),
and never a training task: the training data draw their episode seeds at random from
``[0, 2**31)``, and :func:`check_disjoint` checks before the search that no validation episode's
true weights are a training task's.

The study lives in ``DIR/study.journal`` (Optuna's journal storage with a file backend): rerun
the same command after an interruption and it resumes; finished trials are never rerun, and a
trial the interruption cut short is run again with the same parameters. ``DIR`` holds one search:
another setup (:func:`setup_of`: env, method, space, data, validation, seed), another method's
study, or a search's results without the study that could resume them (``best.json`` copied or
committed without ``study.journal``) are refused, naming what differs; ``overwrite``
(``--overwrite``) deletes the previous search (:data:`TUNE_FILES`) first. The sampler is TPE,
reseeded before each trial from ``seed`` and the number of trials finished, so the same seed
samples the same configs, interrupted or not. A trial whose training raises or yields a
non-finite model or score is recorded as failed (its reason in the trial's ``failure``
attribute), and the search goes on. Each trial records its training wall time and every
validation number as user attributes.

Outputs: ``DIR/best.json`` (the chosen config with its score, the preset's score on the same
episodes, the trial counts and wall times), ``DIR/trials.csv`` (one row per trial) and
``DIR/tuning.png`` (score per trial and the best so far).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import functools
import io
import json
import math
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tldr_gym.defaults import DEFAULTS

#: episode i of the validation set uses seed VALIDATION_SEED + i (test: 100_000 + i, ood: 200_000 + i)
VALIDATION_SEED = 300_000
#: at most this many validation episodes; the splits' base seeds are this far apart, so fewer
#: than this many test or ood episodes never share a seed with a validation episode
MAX_EPISODES = 100_000


@dataclass(frozen=True)
class FloatRange:
    """A float parameter in [low, high], on a log scale if ``log``."""

    low: float
    high: float
    log: bool = False


@dataclass(frozen=True)
class IntRange:
    """An integer parameter in [low, high], on a log scale if ``log``."""

    low: int
    high: int
    log: bool = False


@dataclass(frozen=True)
class Choice:
    """One of a few values (ints, floats, bools or strings)."""

    choices: tuple[Any, ...]


Param = FloatRange | IntRange | Choice
#: search-space names that are not config fields: the hidden width (every hidden layer, the
#: preset's depth kept) and the method's rank (TLDR's number of features, CoDA's context size,
#: which is also the rank of its linear hypernetwork)
SPECIAL_PARAMS = ("width", "rank")


def _space_maml() -> dict[str, Param]:
    return {
        "inner_lr": FloatRange(1e-3, 0.3, log=True),
        "inner_steps": IntRange(1, 5),
        "adapt_steps": IntRange(5, 100, log=True),
        "first_order": Choice((False, True)),
        "steps": IntRange(100, 600, log=True),
        "lr": FloatRange(3e-4, 1e-2, log=True),
        "width": Choice((16, 32, 64)),
    }


def _space_coda(rank: int) -> dict[str, Param]:
    return {
        "rank": IntRange(1, 2 * rank),
        "lr": FloatRange(1e-3, 3e-2, log=True),
        "adapt_lr": FloatRange(1e-2, 1.0, log=True),
        "adapt_steps": IntRange(10, 100, log=True),
        "steps": IntRange(300, 2000, log=True),
        "width": Choice((16, 32, 64)),
    }


def _space_tldr(rank: int) -> dict[str, Param]:
    return {
        "rank": IntRange(rank, 2 * rank),
        "width": Choice((16, 32, 64)),
        "steps": IntRange(300, 2000, log=True),
        "lr": FloatRange(3e-3, 3e-2, log=True),
        "lbfgs_steps": IntRange(0, 300),
    }


#: ``quick``: budgets for smoke tests (their scores are not results)
QUICK_SPACE: dict[str, Param] = {
    "steps": IntRange(2, 8),
    "adapt_steps": IntRange(1, 5),
    "lbfgs_steps": IntRange(0, 3),
    "width": Choice((4, 8)),
}


def tunable_methods() -> tuple[str, ...]:
    """The methods ``tldr-gym tune`` searches: the registered learners with a declared space."""
    from tldr_gym.meta.registry import learner_names

    return tuple(m for m in learner_names() if m in ("maml", "anil", "coda", "tldr"))


def check_method(method: str) -> str:
    """``method`` if it can be tuned; ``ValueError`` listing the tunable ones otherwise."""
    valid = tunable_methods()
    if method not in valid:
        from tldr_gym.meta.registry import learner_names
        from tldr_gym.policies.methods import method_names

        if method in learner_names():
            why = "is not tunable (a learned method without a declared search space)"
        else:
            why = "is not tunable (not a learned method)" if method in method_names() else "is unknown"
        raise ValueError(f"method {method!r} {why}; tunable methods are {', '.join(valid)}")
    return method


def search_space(method: str, env_id: str, quick: bool = False) -> dict[str, Param]:
    """The declared search space of ``method`` on ``env_id`` (names: config fields, or ``width``
    and ``rank``, see :data:`SPECIAL_PARAMS`). Ranks range over r to 2r (TLDR: at least the env's
    true rank r) or 1 to 2r (CoDA); the budgets keep a trial's training near a minute on the arm
    on one core. ``quick`` shrinks the budgets to a smoke test's."""
    from tldr_gym.envs import env_spec

    check_method(method)
    rank = env_spec(env_id).rank
    space: dict[str, Param]
    if method in ("maml", "anil"):
        space = _space_maml()
    elif method == "coda":
        space = _space_coda(rank)
    else:
        space = _space_tldr(rank)
    if quick:
        space.update({k: v for k, v in QUICK_SPACE.items() if k in space})
    return space


def trial_setting(method: str, env_id: str, params: Mapping[str, Any], quick: bool = False) -> dict[str, Any]:
    """The training spec of one trial: the method's env training spec (its preset and data) with
    the trial's ``params`` applied (``width`` sets every hidden layer, ``rank`` the rank)."""
    from tldr_gym.meta.registry import config_class, get_learner
    from tldr_gym.training.learners import training_spec

    spec = training_spec(env_id, method, quick=quick, tuned=False)
    config = dict(spec["config"])
    fields = {f.name for f in dataclasses.fields(config_class(method))}
    for name, value in params.items():
        if name == "width":
            depth = len(config.get("hidden", ())) or 2
            config["hidden"] = [int(value)] * depth
        elif name == "rank":
            if get_learner(method).rank_field is None:
                raise ValueError(f"method {method!r} has no rank; its search space cannot set one")
            spec["rank"] = int(value)
        elif name in fields:
            config[name] = value
        else:
            raise ValueError(
                f"search parameter {name!r} is not a field of {method}'s config; valid names are "
                f"{', '.join(sorted(fields | set(SPECIAL_PARAMS)))}"
            )
    spec["config"] = config
    return spec


def check_space(method: str, space: Mapping[str, Param]) -> None:
    """Every parameter of ``space`` names a config field (or ``width``/``rank``) and is well formed."""
    from tldr_gym.meta.registry import config_class, get_learner

    fields = {f.name for f in dataclasses.fields(config_class(method))}
    names = fields | {"width"} | ({"rank"} if get_learner(method).rank_field is not None else set())
    for name, p in space.items():
        if name not in names:
            raise ValueError(f"search parameter {name!r} is invalid for {method}; valid names are {sorted(names)}")
        if isinstance(p, Choice):
            if not p.choices:
                raise ValueError(f"search parameter {name!r}: a Choice needs at least one value")
        elif isinstance(p, (FloatRange, IntRange)):
            if not p.low <= p.high or (p.log and p.low <= 0):
                raise ValueError(f"search parameter {name!r}: invalid range {p}")
        else:
            raise ValueError(f"search parameter {name!r}: {p!r} is not a FloatRange, IntRange or Choice")


def suggest(trial: Any, space: Mapping[str, Param]) -> dict[str, Any]:
    """The trial's value of every parameter of ``space`` (all drawn up front, so an interrupted
    trial can be run again with the same values)."""
    out: dict[str, Any] = {}
    for name, p in space.items():
        if isinstance(p, FloatRange):
            out[name] = trial.suggest_float(name, p.low, p.high, log=p.log)
        elif isinstance(p, IntRange):
            out[name] = trial.suggest_int(name, p.low, p.high, log=p.log)
        else:
            out[name] = trial.suggest_categorical(name, list(p.choices))
    return out


def space_to_json(space: Mapping[str, Param]) -> dict[str, Any]:
    return {name: {"kind": type(p).__name__, **asdict(p)} for name, p in space.items()}


# -- the validation set ----------------------------------------------------------------------------
def validation_seeds(episodes: int, seed: int = VALIDATION_SEED) -> list[int]:
    """The seeds of the first ``episodes`` validation episodes."""
    return [seed + i for i in range(episodes)]


def check_disjoint(env_id: str, seeds: Sequence[int], tasks: Sequence[Any]) -> None:
    """Raise ``ValueError`` if a validation episode (train split, seed in ``seeds``) has the true
    weights of one of the training ``tasks``: the same dynamics trained on and validated on."""
    import gymnasium as gym

    import tldr_gym  # noqa: F401  (registers the ids)

    trained = np.stack([np.asarray(t.true_weights, dtype=np.float64) for t in tasks])
    env = gym.make(env_id, split="train")
    try:
        for s in seeds:
            _, info = env.reset(seed=s)
            w = np.asarray(info["true_weights"], dtype=np.float64)
            if np.any(np.all(trained == w, axis=1)):
                raise ValueError(f"validation episode seed {s} of {env_id} has a training task's parameters")
    finally:
        env.close()


# -- one trial's training and validation ----------------------------------------------------------
class TrialDiverged(RuntimeError):
    """Training or validation gave a non-finite model or score."""


def train_learner(spec: Mapping[str, Any], tasks: Sequence[Any]) -> tuple[Any, float]:
    """Meta-train the learner of training spec ``spec`` on ``tasks`` (what
    :func:`~tldr_gym.training.learners.train_for_env` does, without saving); the learner and
    the training wall time. Raises :class:`TrialDiverged` when its prior predicts non-finite
    torques on the training inputs."""
    import torch

    from tldr_gym.meta import make_learner

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    learner = make_learner(spec["method"], tasks[0].x.shape[1], tasks[0].y.shape[1], spec["rank"], **spec["config"])
    learner.meta_train(tasks)
    wall = time.perf_counter() - t0
    probe = np.concatenate([t.x[:20] for t in tasks])
    with np.errstate(all="ignore"):
        if not np.all(np.isfinite(learner.prior().predict(probe))):
            raise TrialDiverged("meta-training diverged: the prior predicts non-finite torques")
    return learner, wall


def _episode_length(env: Any, max_steps: int | None) -> int:
    return max_steps or (env.spec.max_episode_steps if env.spec and env.spec.max_episode_steps else 1000)


def _closed_loop(
    env: Any, controller: Callable[[], Any], seeds: Sequence[int], shots: int, max_steps: int | None
) -> dict[str, Any]:
    """The steady RMSE (rad) of a fresh ``controller()`` on each episode ``seeds`` of ``env``, the
    number of diverged episodes and of RuntimeWarnings (adaptations that fell back)."""
    from tldr_gym.evaluation.episode import collect_runtime_warnings
    from tldr_gym.evaluation.loop import rollout
    from tldr_gym.evaluation.metrics import episode_metrics
    from tldr_gym.policies.policy import ControllerPolicy

    n_steps = _episode_length(env, max_steps)
    rmse, diverged = [], 0
    with collect_runtime_warnings() as messages:
        for s in seeds:
            ep = rollout(env, ControllerPolicy(controller()), seed=s, max_steps=n_steps)
            m = episode_metrics(ep["tracking_error"], ep["applied_torque"], shots, n_steps, env.unwrapped.dt)
            rmse.append(m["steady_rmse"])
            diverged += int(ep.diverged)
    return {"steady_rmse": rmse, "diverged": diverged, "warnings": len(messages)}


def validate_learner(
    learner: Any,
    env: Any,
    seeds: Sequence[int],
    shots: int,
    max_steps: int | None = None,
    bandwidth: float = DEFAULTS.bandwidth,
    forgetting: float = DEFAULTS.forgetting,
) -> dict[str, Any]:
    """Closed-loop validation of ``learner`` on the episodes ``seeds`` of ``env``: adapted online
    after ``shots`` transitions (the benchmark's policy) and, on the same episodes, its prior as a
    fixed model. Per episode the steady RMSE (rad) of each, and the counts of diverged episodes
    and RuntimeWarnings (adaptations that fell back)."""
    from tldr_gym.controllers.adaptation import FixedModel
    from tldr_gym.controllers.baselines import make_controller
    from tldr_gym.controllers.learned import online_model

    t0 = time.perf_counter()
    out: dict[str, Any] = {
        "adapted": _closed_loop(
            env,
            lambda: make_controller(env, online_model(learner, shots, forgetting), bandwidth),
            seeds,
            shots,
            max_steps,
        ),
        "prior": _closed_loop(
            env, lambda: make_controller(env, FixedModel(learner.prior()), bandwidth), seeds, shots, max_steps
        ),
    }
    out["wall_time"] = time.perf_counter() - t0
    return out


#: classical controllers scored on the validation episodes beside the trials (no training)
BASELINES = ("nominal", "oracle")


def baseline_scores(env: Any, seeds: Sequence[int], shots: int, max_steps: int | None = None) -> dict[str, float]:
    """The median steady RMSE of each of :data:`BASELINES` on the validation episodes: the bar a
    learned model has to clear (nominal) and the floor (oracle)."""
    from tldr_gym.controllers.baselines import classical_controller

    scores = {}
    for method in BASELINES:
        build = functools.partial(classical_controller, method, env, shots)
        scores[method] = _median(_closed_loop(env, build, seeds, shots, max_steps)["steady_rmse"])
    return scores


# -- the search -----------------------------------------------------------------------------------
@dataclass
class TuneConfig:
    """One ``tldr-gym tune`` search (its setup is saved in the study; a rerun must match it)."""

    env_id: str
    """a registered env id"""
    method: str
    """a learned method: tldr, maml, anil or coda"""
    trials: int
    """trials the search holds when done (a rerun resumes up to this many; failed trials count)"""
    out: str
    """output directory: the study's storage, the training data, best.json, trials.csv, tuning.png"""
    episodes: int = 5
    """validation episodes per trial (train split, seeds VALIDATION_SEED + i)"""
    seed: int = 0
    """seed of the sampler (TPE); the training data and the learners' seeds stay the benchmark's"""
    startup_trials: int = 4
    """trials sampled at random before TPE models the scores"""
    max_steps: int | None = None
    """steps per validation episode (default: the env's episode length)"""
    quick: bool = False
    """smoke-test budgets: the quick training data and a shrunken search space (not results)"""
    preset: bool = True
    """also train and validate the method's current preset on the same episodes (once per DIR)"""
    progress: bool = True
    """show a progress bar over the trials"""
    overwrite: bool = False
    """delete the search in the output directory first (its study and results) and start anew;
    without it another search there is refused"""


#: what a search writes into its directory (``overwrite`` deletes these, and nothing else; the
#: training-data cache is kept: it is reused only when its spec matches)
TUNE_FILES = ("study.journal", "best.json", "trials.csv", "tuning.png", "preset.json")


def validate_config(cfg: TuneConfig) -> TuneConfig:
    """Every name and number checked before any work (a ``ValueError`` naming the valid ones)."""
    from tldr_gym.envs import env_spec
    from tldr_gym.evaluation.harness import check_output_dir
    from tldr_gym.meta.validation import is_int

    env_spec(cfg.env_id)
    check_method(cfg.method)
    for name, low, high in (
        ("trials", 1, None),
        ("episodes", 1, MAX_EPISODES),
        ("seed", 0, 2**31 - 1 - 10**6),
        ("startup_trials", 0, None),
    ):
        v = getattr(cfg, name)
        if not (is_int(v) and v >= low and (high is None or v <= high)):
            rng = f"integers in [{low}, {high}]" if high is not None else f"integers >= {low}"
            raise ValueError(f"{name} = {v!r} is invalid; valid range is {rng}")
    if cfg.max_steps is not None and not (is_int(cfg.max_steps) and cfg.max_steps >= 2):
        raise ValueError(f"max_steps = {cfg.max_steps!r} is invalid; valid range is integers >= 2")
    check_output_dir(cfg.out)
    return cfg


def setup_of(cfg: TuneConfig, space: Mapping[str, Param]) -> dict[str, Any]:
    """What makes two searches the same study (plain JSON data)."""
    from tldr_gym.defaults import default_shots
    from tldr_gym.envs import env_spec
    from tldr_gym.training.learners import training_spec

    return {
        "env_id": cfg.env_id,
        "method": cfg.method,
        "space": space_to_json(space),
        "data": training_spec(cfg.env_id, cfg.method, quick=cfg.quick, tuned=False)["data"],
        "validation": {
            "split": "train",
            "seeds": validation_seeds(cfg.episodes),
            "shots": default_shots(env_spec(cfg.env_id).rank),
            "max_steps": cfg.max_steps,
            "score": "median steady_rmse (rad), second half of each episode",
        },
        "quick": cfg.quick,
        "seed": cfg.seed,
        "startup_trials": cfg.startup_trials,
    }


@contextlib.contextmanager
def _exclusive(directory: Path) -> Iterator[None]:
    """One search per directory at a time: a trial left running in the study is then known to be
    an interrupted one, not another process's (:func:`tldr_gym.outputs.exclusive`)."""
    from tldr_gym.outputs import exclusive

    with exclusive(directory, "tune", "study.lock"):
        yield


def recover_journal(path: Path) -> bool:
    """Check the Optuna journal ``path`` before it is opened, and repair a torn last line.

    Each line of the journal is one JSON record, appended whole; a crash mid-append (a kill, a
    power loss, a full disk) leaves the last line cut short, which Optuna then cannot read or,
    worse, appends the next record onto. Such a last line is cut off (the records before it are
    the whole study up to the crash: at most the last operation is lost, and the search redoes
    it) with a warning naming the file. A damaged line anywhere else is a ``ValueError`` naming
    the file and the line. Returns whether the file was repaired."""
    if not path.is_file():
        return False
    data = path.read_bytes()
    lines = data.split(b"\n")
    if lines and lines[-1] == b"":
        lines.pop()  # the file ends with a newline, as a whole record leaves it
    bad = []
    for i, line in enumerate(lines):
        try:
            json.loads(line)
        except (UnicodeDecodeError, json.JSONDecodeError):
            bad.append(i)
    if not bad:
        return False
    if bad != [len(lines) - 1]:
        raise ValueError(
            f"{path} is damaged at line {bad[0] + 1} of {len(lines)} (not a JSON record), so the search cannot be "
            "resumed; restore the file from a copy, or rerun with --overwrite to start the search over"
        )
    keep = sum(len(line) + 1 for line in lines[:-1])  # up to the end of the last whole record
    with open(path, "r+b") as f:
        f.truncate(keep)
    warnings.warn(
        f"{path}: its last line was cut short (an interrupted write, {len(lines[-1])} bytes): removed, "
        "the search resumes from the record before it",
        RuntimeWarning,
        stacklevel=2,
    )
    return True


def open_study(cfg: TuneConfig, setup: Mapping[str, Any]) -> Any:
    """The study of ``cfg`` in ``DIR/study.journal``, created or loaded; a study there with
    another setup raises ``ValueError`` (use another directory)."""
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    recover_journal(out / "study.journal")
    storage = JournalStorage(JournalFileBackend(str(out / "study.journal")))
    name = f"{cfg.env_id}:{cfg.method}"
    wanted = json.loads(json.dumps(setup))
    for other in optuna.get_all_study_names(storage):
        if other != name:  # another env's or method's search: its best.json would be replaced
            held = optuna.load_study(study_name=other, storage=storage).user_attrs.get("setup") or {}
            raise _setup_refusal(out, other, held, wanted)
    study = optuna.create_study(storage=storage, study_name=name, direction="minimize", load_if_exists=True)
    held = study.user_attrs.get("setup")
    if held is None:
        study.set_user_attr("setup", wanted)
    elif held != wanted:
        raise _setup_refusal(out, name, held, wanted)
    return study


def _setup_refusal(out: Path, name: str, held: Mapping[str, Any], wanted: Mapping[str, Any]) -> ValueError:
    from tldr_gym.outputs import differences, refusal

    return refusal(out, f"a search ({name})", differences(held, wanted) or ["its study"])


def claim_directory(cfg: TuneConfig) -> None:
    """Before a search opens its study: with ``cfg.overwrite`` delete the previous search in
    ``cfg.out`` (:data:`TUNE_FILES`); without, refuse a directory holding a search's results but not
    its study (``study.journal``), which this run could not resume and would replace."""
    from tldr_gym.outputs import HINT, clear, differences, present, read_json

    out = Path(cfg.out)
    if cfg.overwrite:
        clear(out, TUNE_FILES)
        return
    if (out / "study.journal").exists():
        return  # open_study compares the setups
    held = present(out, ("best.json", "trials.csv", "tuning.png"))
    if not held:
        return
    best = read_json(out / "best.json") if "best.json" in held else None
    diffs: list[str] = []
    if isinstance(best, dict):
        finished = best.get("trials", {}).get("finished") if isinstance(best.get("trials"), dict) else None
        diffs = differences(
            {
                "env_id": best.get("env_id"),
                "method": best.get("method"),
                "quick": best.get("quick"),
                "trials": finished,
            },
            {"env_id": cfg.env_id, "method": cfg.method, "quick": cfg.quick, "trials": cfg.trials},
        )
    raise ValueError(
        f"--out {out} holds the results of a search ({', '.join(held)}) but not its study (study.journal): "
        "this run could not resume it and would replace them"
        + (f" ({'; '.join(diffs)})" if diffs else "")
        + f"; {HINT}"
    )


def _finished(trial: Any) -> bool:
    """A trial of the search: complete, or failed for a reason the objective recorded."""
    from optuna.trial import TrialState

    return trial.state == TrialState.COMPLETE or (trial.state == TrialState.FAIL and "failure" in trial.user_attrs)


def _requeue_interrupted(study: Any) -> int:
    """Trials an interruption cut short (left running, or failed without a recorded reason) are
    marked failed and queued again with the same parameters; returns how many."""
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    retried = {t.user_attrs.get("retry_of") for t in trials}
    n = 0
    for t in trials:
        if t.state == TrialState.RUNNING:
            study.tell(t.number, state=TrialState.FAIL)
        elif not (t.state == TrialState.FAIL and "failure" not in t.user_attrs):
            continue
        if t.number not in retried and t.params:
            study.enqueue_trial(dict(t.params), user_attrs={"retry_of": t.number})
            n += 1
    return n


def _median(values: Sequence[float]) -> float:
    return float(np.median(values)) if len(values) else math.nan


def evaluate_setting(
    spec: Mapping[str, Any], tasks: Sequence[Any], env: Any, setup: Mapping[str, Any]
) -> dict[str, Any]:
    """Train the learner of ``spec`` and validate it: its score (median steady RMSE adapted), its
    prior's, the training and validation wall times and the per-episode numbers."""
    learner, train_time = train_learner(spec, tasks)
    val = setup["validation"]
    v = validate_learner(learner, env, val["seeds"], val["shots"], val["max_steps"])
    score = _median(v["adapted"]["steady_rmse"])
    if not math.isfinite(score):
        raise TrialDiverged(f"the validation score is {score}")
    return {
        "score": score,
        "prior_score": _median(v["prior"]["steady_rmse"]),
        "train_time": train_time,
        "validation_time": v["wall_time"],
        "steady_rmse": v["adapted"]["steady_rmse"],
        "prior_steady_rmse": v["prior"]["steady_rmse"],
        "diverged_episodes": v["adapted"]["diverged"],
        "prior_diverged_episodes": v["prior"]["diverged"],
        "adaptation_warnings": v["adapted"]["warnings"],
        "rank": spec["rank"],
        "config": spec["config"],
    }


#: what a trial raising these is: failed (the search goes on); anything else is a bug and stops it
TRIAL_ERRORS = (RuntimeError, ArithmeticError, np.linalg.LinAlgError)


def run_trial(study: Any, cfg: TuneConfig, space: Mapping[str, Param], tasks: Sequence[Any], env: Any) -> Any:
    """Ask the study for one trial, train and validate it, tell the study; the finished trial."""
    from optuna.trial import TrialState

    trial = study.ask()
    try:
        params = suggest(trial, space)
        spec = trial_setting(cfg.method, cfg.env_id, params, cfg.quick)
        try:
            result = evaluate_setting(spec, tasks, env, study.user_attrs["setup"])
        except TRIAL_ERRORS as exc:
            trial.set_user_attr("failure", f"{type(exc).__name__}: {exc}")
            study.tell(trial, state=TrialState.FAIL)
        else:
            for k, v in result.items():
                trial.set_user_attr(k, v)
            study.tell(trial, result["score"])
    except BaseException:  # interrupted: recorded as failed with no reason, retried on resume
        study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)
        raise
    return study.get_trials(deepcopy=False)[trial.number]


def _preset_result(cfg: TuneConfig, setup: Mapping[str, Any], tasks: Sequence[Any], env: Any) -> dict[str, Any]:
    """The method's current preset trained and validated on the same episodes, cached in
    ``DIR/preset.json`` for this setup."""
    from tldr_gym.training.learners import training_spec

    path = Path(cfg.out) / "preset.json"
    spec = training_spec(cfg.env_id, cfg.method, quick=cfg.quick, tuned=False)
    key = json.loads(json.dumps({"setup": setup, "spec": spec}))
    if path.is_file():
        held = json.loads(path.read_text())
        if held.get("key") == key:
            return held["result"]
    try:
        result = evaluate_setting(spec, tasks, env, setup)
    except TRIAL_ERRORS as exc:
        result = {"failure": f"{type(exc).__name__}: {exc}", "rank": spec["rank"], "config": spec["config"]}
    _write_json(path, {"key": key, "result": result})
    return result


def _write_json(path: Path, data: Any) -> None:
    from tldr_gym.outputs import write_json

    write_json(path, data, default=float)


def tune(cfg: TuneConfig, space: Mapping[str, Param] | None = None) -> dict[str, Any]:
    """Run (or resume) the search of ``cfg``; writes ``best.json``, ``trials.csv`` and
    ``tuning.png`` into ``cfg.out`` and returns the content of ``best.json``. ``space`` replaces the
    declared :func:`search_space` (its names are checked)."""
    import gymnasium as gym
    import optuna
    from tqdm.auto import tqdm

    import tldr_gym  # noqa: F401  (registers the ids)
    from tldr_gym.training.transitions import collect_training_data, load_training_data

    cfg = validate_config(cfg)
    space = dict(space) if space is not None else search_space(cfg.method, cfg.env_id, cfg.quick)
    check_space(cfg.method, space)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    setup = setup_of(cfg, space)
    with _exclusive(out):
        from tldr_gym.outputs import remove_stale_temporaries

        remove_stale_temporaries(out)
        claim_directory(cfg)
        study = open_study(cfg, setup)
        _requeue_interrupted(study)
        t0 = time.perf_counter()
        data_path = out / "training_data.npz"
        collect_training_data(setup["data"], str(data_path))
        if "data_time" not in study.user_attrs:  # the first session collected them
            study.set_user_attr("data_time", time.perf_counter() - t0)
        tasks = load_training_data(data_path)
        check_disjoint(cfg.env_id, setup["validation"]["seeds"], tasks)
        env = gym.make(cfg.env_id, split="train")
        try:
            preset = _preset_result(cfg, setup, tasks, env) if cfg.preset else None
            if "baselines" not in study.user_attrs:
                val = setup["validation"]
                study.set_user_attr("baselines", baseline_scores(env, val["seeds"], val["shots"], val["max_steps"]))
            done = sum(_finished(t) for t in study.get_trials(deepcopy=False))
            with tqdm(
                total=cfg.trials,
                initial=min(done, cfg.trials),
                desc=f"tune {cfg.method} {cfg.env_id}",
                disable=not cfg.progress,
            ) as bar:
                while done < cfg.trials:
                    # reseeded per finished trial: an interrupted search samples what an uninterrupted one would
                    study.sampler = optuna.samplers.TPESampler(
                        seed=cfg.seed + done, n_startup_trials=cfg.startup_trials, multivariate=True
                    )
                    trial = run_trial(study, cfg, space, tasks, env)
                    done += 1
                    bar.update(1)
                    best = _best_value(study)
                    bar.set_postfix(score=trial.user_attrs.get("score", "failed"), best=best)
                    write_outputs(study, cfg, setup, preset)
        finally:
            env.close()
        result = write_outputs(study, cfg, setup, preset)
    return result


def _best_value(study: Any) -> float | None:
    from optuna.trial import TrialState

    scores = [t.value for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))]
    return min(scores) if scores else None


def _duration(trial: Any) -> float:
    if trial.datetime_start is None or trial.datetime_complete is None:
        return 0.0
    return (trial.datetime_complete - trial.datetime_start).total_seconds()


def trial_rows(study: Any) -> list[dict[str, Any]]:
    """One row per trial of the search (the log ``trials.csv`` holds)."""
    rows = []
    for t in study.get_trials(deepcopy=False):
        a = t.user_attrs
        rows.append(
            {
                "number": t.number,
                "state": t.state.name,
                "score": a.get("score"),
                "prior_score": a.get("prior_score"),
                "train_time": a.get("train_time"),
                "validation_time": a.get("validation_time"),
                "duration": _duration(t),
                "diverged_episodes": a.get("diverged_episodes"),
                "adaptation_warnings": a.get("adaptation_warnings"),
                **{f"param_{k}": v for k, v in t.params.items()},
                "failure": a.get("failure", "interrupted" if t.state.name == "FAIL" else ""),
                "retry_of": a.get("retry_of", ""),
            }
        )
    return rows


def write_outputs(
    study: Any, cfg: TuneConfig, setup: Mapping[str, Any], preset: Mapping[str, Any] | None
) -> dict[str, Any]:
    """Write ``best.json``, ``trials.csv`` and ``tuning.png`` from the study; ``best.json``'s content."""
    from optuna.trial import TrialState

    from tldr_gym.outputs import write_text

    out = Path(cfg.out)
    rows = trial_rows(study)
    columns = list(dict.fromkeys(k for r in rows for k in r))
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=columns)
    writer.writeheader()
    writer.writerows(rows)
    write_text(out / "trials.csv", text.getvalue())
    trials = study.get_trials(deepcopy=False)
    finished = [t for t in trials if _finished(t)]
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    best: dict[str, Any] = {
        "env_id": cfg.env_id,
        "method": cfg.method,
        "trials": {
            "finished": len(finished),
            "complete": len(complete),
            "failed": len(finished) - len(complete),
            "interrupted": len(trials) - len(finished) - sum(t.state == TrialState.WAITING for t in trials),
        },
        "wall_time": {
            "trials": sum(_duration(t) for t in trials),
            "data": study.user_attrs.get("data_time", 0.0),
            "preset": (preset or {}).get("train_time", 0.0) + (preset or {}).get("validation_time", 0.0),
        },
        "validation": setup["validation"],
        "space": setup["space"],
        "quick": cfg.quick,
        "command": command_line(cfg),
    }
    if complete:
        b = min(complete, key=lambda t: t.value)
        a = b.user_attrs
        best.update(
            {
                "rank": a["rank"],
                "config": a["config"],
                "params": dict(b.params),
                "trial": b.number,
                "score": a["score"],
                "prior_score": a["prior_score"],
                "adapting_helps": a["score"] < a["prior_score"],
                "steady_rmse": a["steady_rmse"],
                "prior_steady_rmse": a["prior_steady_rmse"],
                "train_time": a["train_time"],
            }
        )
    best["baselines"] = study.user_attrs.get("baselines", {})
    if preset is not None:
        best["preset"] = dict(preset)
        if complete and "score" in preset:
            best["better_than_preset"] = best["score"] < preset["score"]
    best["wall_time"]["total"] = sum(best["wall_time"].values())
    _write_json(out / "best.json", best)
    plot_trials(out / "tuning.png", rows, preset, best["baselines"], f"{cfg.method} on {cfg.env_id}")
    return best


def command_line(cfg: TuneConfig) -> str:
    """The command that reruns (or resumes) this search."""
    parts = ["tldr-gym tune", f"--env {cfg.env_id}", f"--method {cfg.method}", f"--trials {cfg.trials}"]
    parts += [f"--out {cfg.out}", f"--episodes {cfg.episodes}", f"--seed {cfg.seed}"]
    if cfg.startup_trials != TuneConfig.startup_trials:
        parts.append(f"--startup-trials {cfg.startup_trials}")
    if cfg.max_steps is not None:
        parts.append(f"--max-steps {cfg.max_steps}")
    if cfg.quick:
        parts.append("--quick")
    if not cfg.preset:
        parts.append("--no-preset")
    return " ".join(parts)


def plot_trials(
    path: Path,
    rows: Sequence[Mapping[str, Any]],
    preset: Mapping[str, Any] | None,
    baselines: Mapping[str, float],
    title: str,
) -> None:
    """Score per trial (adapted and prior; failed trials marked at the top), the best so far, and the
    preset's and the classical baselines' scores on the same episodes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, ax = plt.subplots(figsize=(7, 4))
    done = [r for r in rows if r["score"] is not None]
    failed = [r["number"] for r in rows if r["state"] == "FAIL"]
    if done:
        n = [r["number"] for r in done]
        ax.plot(n, [r["score"] for r in done], "o", label="adapted (trial score)")
        ax.plot(n, [r["prior_score"] for r in done], "x", color="grey", label="unadapted prior")
        best = np.minimum.accumulate([r["score"] for r in done])
        ax.step(n, best, where="post", color="black", label="best so far")
    if preset is not None and preset.get("score") is not None:
        ax.axhline(preset["score"], color="tab:red", linestyle="--", label="current preset")
    styles = {"nominal": ("tab:green", "-."), "oracle": ("tab:purple", ":")}
    for name, score in baselines.items():
        color, style = styles.get(name, ("tab:brown", ":"))
        ax.axhline(score, color=color, linestyle=style, label=name)
    ax.set_yscale("log")
    if failed:
        top = ax.get_ylim()[1] if done else 1.0
        ax.plot(failed, [top] * len(failed), "v", color="tab:red", clip_on=False, label="failed")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("trial")
    ax.set_ylabel("median steady RMSE (rad)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    from tldr_gym.outputs import save_figure

    save_figure(fig, path, dpi=100)
    plt.close(fig)
