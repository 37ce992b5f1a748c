"""``tldr-gym benchmark`` (``make benchmark``): the default suite.

For each env (Pendulum-v0, TwoLinkArm-v0, Acrobot-v0) it collects seeded closed-loop rollouts of
the training split (plus their off-manifold copies), meta-trains TLDR, MAML and CoDA with the
env's presets (:mod:`tldr_gym.training.learners`: exactly what ``tldr-gym train --env`` trains),
each skipped when a checkpoint of the same spec exists; the RL baselines are the policies shipped
in the package (``--retrain-rl``, or one not shipped: trained for ``rl_steps``, skipped likewise),
one training seed's, not pooled over ``--seeds``; then it evaluates every
method on the test and ood splits at K = r shots, a shots sweep and a payload scenario, prints the
summary tables and checks the targets. Everything lands under ``out``; a rerun reuses finished
checkpoints and episodes.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tldr_gym.defaults import DEFAULTS, default_shots
from tldr_gym.outputs import write_text
from tldr_gym.training.learners import train_for_env, trained_spec, training_spec
from tldr_gym.training.transitions import collect_training_data, data_spec

SUITE_ENVS = ("tldr_gym/Pendulum-v0", "tldr_gym/TwoLinkArm-v0", "tldr_gym/Acrobot-v0")
SUITE_METHODS = ("oracle", "nominal", "pd", "regressor", "tldr", "tldr-rb", "maml", "coda", "ppo", "ppo-residual")
#: SAC training steps per env (quick: QUICK_RL_STEPS)
RL_STEPS = 4000
QUICK_RL_STEPS = 64
QUICK_NOTE = (
    "--quick trains tiny models on tiny data: a smoke test of the pipeline. Its tables and "
    "target checks are not results."
)


@dataclass
class SuiteConfig:
    """The default benchmark (saved as ``out/suite.json``). The learners' budgets are their
    per-env presets (:func:`tldr_gym.meta.registry.learner_preset`), the data spec the env's
    (:func:`tldr_gym.training.transitions.data_spec`)."""

    out: str = "runs/benchmark"
    """output directory (reruns reuse it)"""
    episodes: int = 20
    """episodes per method and case"""
    rl_steps: int | None = None
    """training steps per env of each RL baseline with retrain_rl (None: 4000; quick: 64)"""
    retrain_rl: bool = False
    """train the RL baselines (rl_steps each) instead of evaluating the policies shipped in the package"""
    bandwidth: float | None = None
    """error-dynamics bandwidth (rad/s); default: each case's sensing mode's, 5 in ideal sensing and
    30 in realistic (tldr_gym.defaults.default_bandwidth)"""
    n_jobs: int = 2
    """worker processes"""
    backend: str = "joblib"
    """where the data collection, training and evaluation jobs run: joblib (n_jobs local worker
    processes), dask (the workers of the Dask scheduler at ``scheduler``) or serial"""
    scheduler: str | None = None
    """the Dask scheduler's address with backend dask, e.g. tcp://127.0.0.1:8786 (trusted clusters
    only: Dask's transport unpickles what it receives)"""
    quick: bool = False
    """tiny budgets: a smoke test of the pipeline, not a benchmark"""
    seed: int = DEFAULTS.seed
    """seed of the training data, the learners and SAC"""
    seeds: int = 1
    """training seeds per learned method and SAC (seed, seed + 1, ...): each case pools their
    episodes, its intervals resampling seeds, then episodes"""
    envs: tuple[str, ...] = SUITE_ENVS
    """envs of the suite"""
    methods: tuple[str, ...] = SUITE_METHODS
    """methods evaluated"""
    splits: tuple[str, ...] = ("test", "ood")
    """splits evaluated"""
    references: tuple[str, ...] = ("sinusoids", "fast_sinusoids", "min_jerk", "chirp")
    """reference families evaluated on every env and split (the models train on sinusoids only: the
    others are motions never trained on)"""
    sensing: tuple[str, ...] = ("ideal", "realistic")
    """sensing modes evaluated on every env, split and reference family"""
    scenarios: tuple[str, ...] = ("payload", "friction", "disturbance")
    """scenarios evaluated on TwoLinkArm-v0's test split (sinusoids, ideal sensing); the friction
    scenario's learned models train on data with friction"""
    shots_per_rank: float = DEFAULTS.shots_per_rank
    """adaptation shots of every adaptive method: K = max(1, round(f r)), r the env's true rank
    (1: K = r, the paper's "about r samples")"""
    sweep: tuple[float, ...] = (0.5, 2.0, 4.0)
    """shots sweep of the adaptive methods on the test split: K = max(1, round(f r)) for each f,
    next to the main K (empty: no sweep)"""
    extra: dict[str, Any] = field(default_factory=dict)
    """free-form notes saved with the config"""
    batch_size: int | None = 20
    """episodes run in lockstep per evaluation job (evaluate's batch_size; None: one job per
    episode). Measured on the suite: every median equal to the per-episode path to 3 digits (the
    oracle's 1e-15 torque errors aside), the evaluation 1.4x faster"""
    overwrite: bool = False
    """replace a previous suite of another configuration in out on purpose: delete its results
    (checkpoints, case folders, summaries; the data cache is kept) first"""

    def budgets(self) -> SuiteConfig:
        for name, low in (("episodes", 1), ("n_jobs", 1), ("seed", 0), ("seeds", 1)):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= low):
                raise ValueError(f"{name} = {value!r} is invalid; valid range is integers >= {low}")
        from tldr_gym.evaluation.harness import BACKENDS

        if self.backend not in BACKENDS:
            raise ValueError(f"backend = {self.backend!r} is invalid; valid backends are {', '.join(BACKENDS)}")
        if (self.backend == "dask") != (self.scheduler is not None):
            raise ValueError(
                f"scheduler = {self.scheduler!r} with backend = {self.backend!r}: backend dask needs a scheduler "
                "address (tcp://host:port), and only it takes one"
            )
        if self.batch_size is not None and not (
            isinstance(self.batch_size, int) and not isinstance(self.batch_size, bool) and self.batch_size >= 1
        ):
            raise ValueError(f"batch_size = {self.batch_size!r} is invalid; valid range is integers >= 1 or None")
        if self.rl_steps is not None and not (isinstance(self.rl_steps, int) and self.rl_steps >= 1):
            raise ValueError(f"rl_steps = {self.rl_steps!r} is invalid; valid range is integers >= 1")
        from tldr_gym.envs.reference import REFERENCE_FAMILIES

        unknown = [name for name in self.references if name not in REFERENCE_FAMILIES]
        if unknown or not self.references:
            raise ValueError(
                f"references = {list(self.references)} is invalid; valid families are {', '.join(REFERENCE_FAMILIES)}"
            )
        for f in (self.shots_per_rank, *self.sweep):
            if not (isinstance(f, (int, float)) and f > 0):
                raise ValueError(f"shots factor {f!r} is invalid; valid range is (0, inf) (K = f x r)")
        from tldr_gym.evaluation.episode import SCENARIOS, check_sensing

        for mode in self.sensing:
            check_sensing(mode)
        bad = [s for s in self.scenarios if s not in SCENARIOS or s == "none"]
        if bad:
            raise ValueError(f"scenarios = {list(self.scenarios)} is invalid; valid scenarios are {SCENARIOS[1:]}")
        if self.rl_steps is None:
            self.rl_steps = QUICK_RL_STEPS if self.quick else RL_STEPS
        if self.quick:
            self.episodes = min(self.episodes, 2)
            self.sweep = self.sweep[:1]
            self.references = self.references[:2]
            self.sensing = self.sensing[:1]
        return self


def env_name(env_id: str) -> str:
    return env_id.split("/")[-1]


#: the suite's fields that define its results: another value of one in the same out is refused
#: (the models would be retrained in place); envs, methods, splits, references, sensing modes,
#: scenarios, seeds, episodes and the sweep may change on a rerun (each case's folder is one
#: evaluate configuration, extended or reused)
IDENTITY_FIELDS = ("quick", "seed", "rl_steps", "retrain_rl", "bandwidth", "shots_per_rank")


def claim_suite(cfg: SuiteConfig) -> None:
    """Refuse an ``out`` holding a suite of another configuration (``suite.json``; :data:`IDENTITY_FIELDS`)
    unless ``cfg.overwrite``, which deletes the previous suite's results first (not its data cache)."""
    from tldr_gym.envs import env_ids
    from tldr_gym.outputs import check_same, clear, read_json

    out = Path(cfg.out)
    if cfg.overwrite:
        names = ("suite.json", "summary.md", "summary.json", "steady_by_family-*.png", "checkpoints")
        clear(out, (*names, *(env_name(e) for e in env_ids())))
        return
    held = read_json(out / "suite.json")
    if isinstance(held, dict):
        wanted = asdict(cfg)
        check_same(
            out, "a benchmark", {k: held.get(k) for k in IDENTITY_FIELDS}, {k: wanted[k] for k in IDENTITY_FIELDS}
        )


def train_sac(env_id: str, steps: int, seed: int, directory: str, method: str = "sac") -> dict[str, Any]:
    """Train the RL baseline ``method`` (``sac``, ``sac-residual``, ...) into ``directory``."""
    from tldr_gym.policies.rl_checkpoints import split_method
    from tldr_gym.training.rl import RLConfig, train_rl

    algo, residual = split_method(method)
    # overwrite: the suite trains only where its own check (_sac_done) found no policy of this spec
    cfg = RLConfig(env_id, steps, directory, algo=algo, residual=residual, seed=seed, overwrite=True)
    meta = train_rl(cfg, progress=False)
    return {"env_id": env_id, "method": method, "wall_time": meta["wall_time"]}


def _sac_done(directory: Path, env_id: str, steps: int, seed: int, method: str = "sac") -> bool:
    from tldr_gym.policies.rl_checkpoints import RL_FORMAT

    try:
        cfg = json.loads((directory / "config.json").read_text())
    except (OSError, ValueError):
        return False
    training = cfg.get("training", {}) if isinstance(cfg, dict) else {}
    return (
        (directory / "policy.safetensors").is_file()
        and cfg.get("format") == RL_FORMAT
        and cfg.get("method") == method
        and cfg.get("env_id") == env_id
        and training.get("steps") == steps
        and training.get("seed") == seed
    )


def use_shipped_rl(cfg: SuiteConfig, out: Path) -> set[tuple[str, str]]:
    """Without ``retrain_rl``: the (env, method) of the suite's RL baselines shipped in the package,
    each copied to its env's checkpoint folder (the first seed's). The others are trained, as with
    ``retrain_rl``."""
    import shutil

    from tldr_gym import pretrained
    from tldr_gym.policies.methods import get_method

    if cfg.retrain_rl:
        return set()
    available = set(pretrained.available())
    shipped = set()
    for env_id in cfg.envs:
        for m in [m for m in cfg.methods if get_method(m).group == "rl" and (env_id, m) in available]:
            source = pretrained.path(env_id, m)
            target = checkpoint_dir(out, env_id, cfg.seed, cfg.seed) / m
            target.mkdir(parents=True, exist_ok=True)
            for name in ("config.json", "policy.safetensors"):
                shutil.copyfile(source / name, target / name)
            shipped.add((env_id, m))
    return shipped


def check_targets(summary: list[dict[str, Any]], shots: int) -> list[str]:
    """The suite's targets for TLDR (against the oracle, nominal, the other learners, PD, SAC and the
    true regressor), each line PASS or FAIL with the numbers."""
    s = {row["method"]: row for row in summary}
    lines: list[str] = []
    if "tldr" not in s:
        return lines

    def line(ok: bool, text: str) -> None:
        lines.append(f"{'PASS' if ok else 'FAIL'}  {text}")

    t = s["tldr"]
    if "oracle" in s:
        bound = 1.5 * s["oracle"]["median_rmse_after_adaptation"] + 1e-3
        line(
            t["median_rmse_after_adaptation"] <= bound,
            f"tldr median rmse_after_adaptation {t['median_rmse_after_adaptation']:.2e} <= 1.5 x oracle + 1e-3 "
            f"= {bound:.2e} (K = {shots})",
        )
    if "nominal" in s:
        line(
            5 * t["median_rmse"] <= s["nominal"]["median_rmse"],
            f"tldr median rmse {t['median_rmse']:.2e} at least 5x below nominal {s['nominal']['median_rmse']:.2e}",
        )
    for m in ("maml", "coda", "pd", "sac", "ppo", "ppo-residual"):
        if m in s:
            line(
                t["median_rmse"] < s[m]["median_rmse"],
                f"tldr median rmse {t['median_rmse']:.2e} below {m} {s[m]['median_rmse']:.2e}",
            )
    if "regressor" in s:
        line(
            t["median_rmse"] <= 2 * s["regressor"]["median_rmse"],
            f"tldr median rmse {t['median_rmse']:.2e} within 2x of regressor {s['regressor']['median_rmse']:.2e}",
        )
    return lines


ROW_KEYS = (
    "median_rmse",
    "median_steady_rmse",
    "steady_rmse_ci95",
    "median_transient_rmse",
    "median_max_error",
    "median_torque_error",
    "fallbacks",
    "diverged",
    "episodes",
)


@dataclass(frozen=True)
class Case:
    """One evaluation of the suite: an env, a split, a reference family, a sensing mode and a scenario."""

    env_id: str
    split: str
    reference: str = "sinusoids"
    sensing: str = "ideal"
    scenario: str = "none"

    @property
    def directory(self) -> str:
        """Its folder under ``out/<env>/``: the split, then whatever differs from the defaults
        (``test``, ``ood-chirp``, ``test-payload``)."""
        parts = [self.split]
        parts += [v for v, default in ((self.reference, "sinusoids"), (self.sensing, "ideal")) if v != default]
        parts += [self.scenario] if self.scenario != "none" else []
        return "-".join(parts)

    @property
    def label(self) -> str:
        return f"{env_name(self.env_id)}/{self.directory}"


SCENARIO_ENV = "tldr_gym/TwoLinkArm-v0"
#: methods left out of a scenario: PD and SAC under the payload (they have no model to adapt), the
#: RL baselines under friction and the disturbance (their policies trained without them)
SCENARIO_EXCLUDES = {
    "payload": ("pd", "sac"),
    "friction": ("sac", "sac-residual", "ppo", "ppo-residual"),
    "disturbance": ("sac", "sac-residual", "ppo", "ppo-residual"),
}


def suite_cases(cfg: SuiteConfig) -> list[Case]:
    """The suite's cases: every env x split x reference family x sensing mode, then the scenarios
    on the arm's test split."""
    cases = [
        Case(e, s, reference=r, sensing=m)
        for e in cfg.envs
        for s in cfg.splits
        for r in cfg.references
        for m in cfg.sensing
    ]
    if SCENARIO_ENV in cfg.envs:
        cases += [Case(SCENARIO_ENV, "test", scenario=s) for s in cfg.scenarios]
    return cases


def config_sources(env_ids: Sequence[str], methods: Sequence[str], quick: bool) -> list[str]:
    """Per env and learned method, which config trains it: the one ``tldr-gym tune`` chose (its
    trials and validation scores against the preset's) or the registry's preset."""
    lines = []
    for env_id in env_ids:
        for m in methods:
            tuned = training_spec(env_id, m, quick).get("tuned")
            if tuned is None:
                lines.append(f"{env_name(env_id)}/{m}: preset")
            else:
                lines.append(
                    f"{env_name(env_id)}/{m}: tuned ({tuned['trials']} trials; validation steady RMSE "
                    f"{tuned['score']:.2e} against the preset's {tuned['preset_score']:.2e}: `{tuned['command']}`)"
                )
    return lines


def friction_models(cfg: SuiteConfig) -> bool:
    """Whether the suite trains models on friction data (for its friction scenario)."""
    return "friction" in cfg.scenarios and SCENARIO_ENV in cfg.envs


def result_rows(case: Case, summary: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``summary.json``'s rows: one per case and method (``seeds``: the training seeds pooled)."""
    return [
        {
            "env": case.env_id,
            "split": case.split,
            "reference": case.reference,
            "sensing": case.sensing,
            "scenario": case.scenario,
            "method": s["method"],
            "seeds": s.get("seeds", 1),
            **{k: s.get(k) for k in ROW_KEYS},
        }
        for s in summary
    ]


def training_seeds(cfg: SuiteConfig) -> list[int]:
    """The training seeds of the learned and RL methods: ``seed`` to ``seed + seeds - 1``."""
    return list(range(cfg.seed, cfg.seed + cfg.seeds))


def _variant(env_id: str, friction: bool) -> str:
    return env_name(env_id) + ("-friction" if friction else "")


def checkpoint_dir(out: Path, env_id: str, seed: int, first: int, friction: bool = False) -> Path:
    """Where the models of ``env_id`` trained with ``seed`` live (the first seed's at the top;
    ``friction``: the models trained on data with friction, ``<env>-friction``)."""
    base = out / "checkpoints" if seed == first else out / "checkpoints" / f"seed{seed}"
    return base / _variant(env_id, friction)


def data_path(out: Path, env_id: str, seed: int, first: int, friction: bool = False) -> str:
    """The meta-training data of ``env_id`` drawn with ``seed`` (``friction``: with friction)."""
    name = _variant(env_id, friction) + ("" if seed == first else f"-seed{seed}")
    return str(out / "data" / f"{name}.npz")


def evaluate_case(
    cfg: SuiteConfig,
    case: Case,
    methods: list[str],
    directory: Path,
    checkpoints: Path,
    shots: int,
    sweep: list[int] | None = None,
) -> dict[str, Any]:
    """``tldr-gym evaluate`` of ``methods`` on ``case`` with the models under ``checkpoints``."""
    from tldr_gym.evaluation.harness import EvaluateConfig, evaluate

    return evaluate(
        EvaluateConfig(
            env_id=case.env_id,
            methods=methods,
            out=str(directory),
            shots=shots,
            sweep=sweep or [],
            episodes=cfg.episodes,
            split=case.split,
            scenario=case.scenario,
            reference=case.reference,
            sensing=case.sensing,
            checkpoints=str(checkpoints),
            bandwidth=cfg.bandwidth,
            n_jobs=cfg.n_jobs,
            backend=cfg.backend,
            scheduler=cfg.scheduler,
            batch_size=cfg.batch_size,
        ),
        checkpoints_may_change=True,  # the suite retrains a model in place when its spec changes
    )


def pooled(
    doc: dict[str, Any], results: list[dict[str, Any]], methods: list[str], seeds: int, case: Case
) -> dict[str, Any]:
    """``doc`` (an evaluate run of the first seed) with its summary, table and oracle check redone
    on ``results``: every seed's episodes of the trained methods (``training_seed``) and the other
    methods' episodes once. The oracle check, as evaluate's, only where the true model is the
    floor (ideal sensing, no external disturbance)."""
    from tldr_gym.evaluation import report

    summary = report.summarise(results, methods)
    title = doc["table"].split("\n", 1)[0].strip("*") + f", {seeds} training seeds"
    table = report.markdown_table(summary, title)
    oracle_is_floor = case.sensing == "ideal" and case.scenario != "disturbance"
    below = report.below_the_oracle(summary) if oracle_is_floor else []
    if below:
        table += "\n\n" + "\n".join(f"> **check**: {line}" for line in below)
    return {**doc, "results": results, "summary": summary, "below_the_oracle": below, "table": table}


def run_jobs(cfg: SuiteConfig, jobs: list[Any]) -> Iterator[Any]:
    """The results of ``jobs`` (joblib ``delayed`` calls: function, arguments) as they complete, on
    ``cfg.backend``: joblib's ``n_jobs`` worker processes, the Dask cluster at ``cfg.scheduler``
    (its workers import the package; a user's own learners are shipped with each job), or here."""
    if cfg.backend == "serial" or (cfg.backend == "joblib" and cfg.n_jobs == 1):
        for fn, args, kwargs in jobs:
            yield fn(*args, **kwargs)
    elif cfg.backend == "joblib":
        from joblib import Parallel

        yield from Parallel(n_jobs=cfg.n_jobs, return_as="generator_unordered")(jobs)
    else:
        from distributed import as_completed

        from tldr_gym.evaluation.harness import dask_client
        from tldr_gym.policies.methods import plugins

        extra = plugins()
        assert cfg.scheduler is not None  # budgets() requires one with backend dask
        with dask_client(cfg.scheduler) as client:
            futures = [client.submit(_with_plugins, extra, f, *args, pure=False, **kw) for f, args, kw in jobs]
            for fut in as_completed(futures):
                yield fut.result()


def _with_plugins(extra: Any, fn: Any, *args: Any, **kwargs: Any) -> Any:
    extra.install()  # a user's own learners and methods, in the Dask worker
    return fn(*args, **kwargs)


def mj_step_us(env_id: str, steps: int = 2000, rounds: int = 5) -> float:
    """Microseconds of one raw ``mujoco.mj_step`` of ``env_id``'s model (a seeded episode's), the
    fastest of ``rounds`` runs of ``steps`` (the floor of any step of that env)."""
    import gymnasium as gym
    import mujoco

    env = gym.make(env_id)
    env.reset(seed=0)
    base: Any = env.unwrapped
    model, start = base.model, base.data
    best = math.inf
    for _ in range(rounds):
        data = mujoco.MjData(model)
        data.qpos[:], data.qvel[:] = start.qpos, start.qvel
        t = time.perf_counter()
        for _ in range(steps):
            mujoco.mj_step(model, data)
        best = min(best, time.perf_counter() - t)
    env.close()
    return best / steps * 1e6


def physics_cost(evaluation_wall_time: float, steps_ran: dict[str, int]) -> dict[str, Any]:
    """The evaluation's wall time against its physics: the episode-steps it simulated per env times
    that env's :func:`mj_step_us`, and their ratio (``physics_ratio``; None when nothing ran)."""
    us = {env_id: mj_step_us(env_id) for env_id, n in steps_ran.items() if n}
    physics = sum(steps_ran[e] * us[e] for e in us) * 1e-6
    return {
        "evaluation_wall_time": evaluation_wall_time,
        "episode_steps": int(sum(steps_ran.values())),
        "mj_step_us": us,
        "physics_seconds": physics,
        "physics_ratio": evaluation_wall_time / physics if physics > 0 else None,
    }


def run_suite(cfg: SuiteConfig) -> dict[str, Any]:
    from joblib import delayed

    from tldr_gym.envs import env_spec
    from tldr_gym.evaluation.harness import check_output_dir
    from tldr_gym.policies.methods import check_methods, get_method

    cfg = cfg.budgets()
    for e in cfg.envs:
        env_spec(e)
    check_methods(list(cfg.methods))
    check_output_dir(cfg.out)
    if cfg.quick:
        print(f"benchmark: {QUICK_NOTE}", flush=True)
    out = Path(cfg.out)
    claim_suite(cfg)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "suite.json", json.dumps(asdict(cfg), indent=1))
    t0 = time.perf_counter()

    # 1. each env's meta-training data, collected once; then the training jobs not done yet
    learned = [m for m in cfg.methods if get_method(m).group == "learned"]
    seeds = training_seeds(cfg)
    # (env, friction range): every env's models, and the arm's trained on friction data
    variants: list[tuple[str, Any]] = [(e, None) for e in cfg.envs]
    if friction_models(cfg):
        from tldr_gym.envs.scenarios import DEFAULT_FRICTION

        variants.append((SCENARIO_ENV, DEFAULT_FRICTION))
    if learned:
        print("benchmark: collecting meta-training data", flush=True)
        data_jobs = [
            delayed(collect_training_data)(
                data_spec(e, cfg.quick, s, friction=f), data_path(out, e, s, cfg.seed, f is not None)
            )
            for s in seeds
            for e, f in variants
        ]
        for r in run_jobs(cfg, data_jobs):
            print(f"  data for {r['env_id']} in {r['wall_time']:.0f} s", flush=True)
    shipped_rl = use_shipped_rl(cfg, out)
    if shipped_rl:
        names = ", ".join(f"{env_name(e)}/{m}" for e, m in sorted(shipped_rl))
        print(f"benchmark: RL baselines shipped in the package (--retrain-rl to train them): {names}", flush=True)
    jobs = []
    assert cfg.rl_steps is not None  # set by the config's __post_init__
    for s in seeds:
        for env_id, friction in variants:
            ck = checkpoint_dir(out, env_id, s, cfg.seed, friction is not None)
            data = data_path(out, env_id, s, cfg.seed, friction is not None)
            for m in learned:
                spec = training_spec(env_id, m, cfg.quick, s, friction=friction)
                if trained_spec(ck / m) != spec:
                    jobs.append(delayed(train_for_env)(spec, str(ck / m), data))
            for m in [m for m in cfg.methods if get_method(m).group == "rl" and (env_id, m) not in shipped_rl]:
                if friction is None and not _sac_done(ck / m, env_id, cfg.rl_steps, s, m):
                    jobs.append(delayed(train_sac)(env_id, cfg.rl_steps, s, str(ck / m), m))
    configs = config_sources(cfg.envs, learned, cfg.quick)
    if configs:
        print("benchmark: learner configs\n" + "\n".join(f"  {line}" for line in configs), flush=True)
    print(f"benchmark: {len(jobs)} training job(s) to run", flush=True)
    timings = []
    if jobs:
        from tqdm.auto import tqdm

        with tqdm(total=len(jobs), desc="meta-train / RL") as bar:
            for r in run_jobs(cfg, jobs):
                timings.append(r)
                bar.update(1)
                bar.write(f"  trained {r['method']} on {r['env_id']} in {r['wall_time']:.0f} s")
    t_train = time.perf_counter() - t0

    # 2. evaluation
    t_eval = time.perf_counter()
    steps_ran: dict[str, int] = {}  # per env, the episode-steps this run simulated (not the reused)
    tables, checks, docs, sweeps = [], [], {}, {}
    rows: list[dict[str, Any]] = []
    cases = suite_cases(cfg)
    for n, case in enumerate(cases, 1):
        print(f"benchmark: case {n} of {len(cases)}: {case.label}", flush=True)
        methods = [m for m in cfg.methods if m not in SCENARIO_EXCLUDES.get(case.scenario, ())]
        friction = case.scenario == "friction"
        rank = env_spec(case.env_id).rank
        shots = default_shots(rank, cfg.shots_per_rank)
        main_case = (case.split, case.reference, case.sensing, case.scenario) == ("test", "sinusoids", "ideal", "none")
        sweep = sorted({default_shots(rank, f) for f in cfg.sweep}) if main_case else []
        case_dir = out / env_name(case.env_id) / case.directory

        doc = evaluate_case(
            cfg, case, methods, case_dir, checkpoint_dir(out, case.env_id, cfg.seed, cfg.seed, friction), shots, sweep
        )
        steps_ran[case.env_id] = steps_ran.get(case.env_id, 0) + doc["steps_ran"]
        # the shipped RL policies are one training seed's: not pooled over seeds
        trained = [m for m in methods if get_method(m).needs == "checkpoint" and (case.env_id, m) not in shipped_rl]
        if len(seeds) > 1 and trained:
            # the other training seeds' models on the same episodes, pooled with the first seed's
            results = [dict(r, training_seed=cfg.seed) if r["method"] in trained else r for r in doc["results"]]
            for s in seeds[1:]:
                where = checkpoint_dir(out, case.env_id, s, cfg.seed, friction)
                more = evaluate_case(cfg, case, trained, case_dir / f"seed{s}", where, shots)
                steps_ran[case.env_id] += more["steps_ran"]
                results += [dict(r, training_seed=s) for r in more["results"]]
            doc = pooled(doc, results, methods, len(seeds), case)
        docs[case.label] = doc["summary"]
        rows.extend(result_rows(case, doc["summary"]))
        if "shots_sweep" in doc:
            sweeps[case.label] = doc["shots_sweep"]
        tables.append(doc["table"])
        trained_family = (case.reference, case.sensing, case.scenario) == ("sinusoids", "ideal", "none")
        target_lines = check_targets(doc["summary"], doc["shots"]) if trained_family else []
        target_lines += [f"CHECK  {line}" for line in doc.get("below_the_oracle", [])]
        if target_lines:
            checks.append(f"**{case.label}**\n\n" + "\n".join(f"    {ln}" for ln in target_lines))
        print("\n" + doc["table"] + ("\n\n" + "\n".join(target_lines) if target_lines else ""), flush=True)
    wall = time.perf_counter() - t0
    physics = physics_cost(time.perf_counter() - t_eval, steps_ran)
    text = (
        ("> " + QUICK_NOTE + "\n\n" if cfg.quick else "")
        + "\n\n".join(tables)
        + "\n\n## Targets\n\n"
        + "\n\n".join(checks)
        + ("\n\n## Learner configs\n\n" + "\n".join(f"- {line}" for line in configs) if configs else "")
        + f"\n\nThis run: training {t_train:.0f} s, total {wall:.0f} s (what it reused from earlier runs, checkpoints "
        "and episodes, is not counted)."
        + (
            f" Evaluation {physics['evaluation_wall_time']:.0f} s for {physics['episode_steps']} episode-steps: "
            f"{physics['physics_ratio']:.1f}x their cost in mj_step alone ({physics['physics_seconds']:.1f} s)."
            if physics["physics_ratio"] is not None
            else ""
        )
        + "\n"
    )
    write_text(out / "summary.md", text)
    from tldr_gym.evaluation import report

    for mode in dict.fromkeys(r["sensing"] for r in rows):
        chosen = [r for r in rows if r["sensing"] == mode and r["scenario"] == "none"]
        if chosen:
            title = f"steady tracking error per reference family, {mode} sensing"
            report.plot_families(out / f"steady_by_family-{mode}.png", chosen, title)
    write_text(
        out / "summary.json",
        json.dumps(
            {
                "rows": rows,
                "summaries": docs,
                "shots_sweeps": sweeps,
                "training": timings,
                "wall_time": wall,
                "physics_ratio": physics["physics_ratio"],
                "evaluation": physics,
                "quick": cfg.quick,
            },
            indent=1,
        ),
    )
    print(f"\nbenchmark: done in {wall:.0f} s (training {t_train:.0f} s); wrote {out}/summary.md")
    if cfg.quick:
        print(f"benchmark: {QUICK_NOTE}")
    return {"rows": rows, "summaries": docs, "wall_time": wall}
