"""``tldr-gym evaluate``: every method on the same seeded episodes, resumable, in parallel.

Each episode is an :class:`~tldr_gym.evaluation.episode.EpisodeJob`. Its result is written to
``DIR/episodes/<method>_k<K>_<scenario>_ep<i>.json`` as soon as it completes (atomically), and a
rerun skips every episode whose file holds the same job: an interrupted sweep loses nothing.
Jobs run with joblib (processes on one machine) or on a Dask cluster (``backend="dask"``).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tldr_gym.evaluation.episode import EpisodeJob, check_scenario, run_job
from tldr_gym.evaluation.methods import (
    ADAPTIVE_METHODS,
    LEARNED_METHODS,
    RL_METHODS,
    check_methods,
    checkpoint_path,
)

BACKENDS = ("joblib", "dask", "serial")
#: episode i of a split uses seed SPLIT_SEEDS[split] + i (train tasks use other seeds)
SPLIT_SEEDS = {"train": 0, "test": 100_000, "ood": 200_000}


@dataclass
class EvaluateConfig:
    """One ``tldr-gym evaluate`` run (saved as ``DIR/config.json``)."""

    env_id: str
    """a registered env id"""
    methods: list[str]
    """methods to run (see :data:`tldr_gym.evaluation.methods.METHODS`)"""
    out: str
    """output directory"""
    episodes: int = 20
    """seeded episodes per method"""
    split: str = "test"
    """parameter split of the episodes"""
    shots: int | None = None
    """adaptation shots K (default 2r, r the env's true rank)"""
    sweep: list[int] = field(default_factory=list)
    """extra K values for the shots sweep (adaptive methods only)"""
    scenario: str = "none"
    """"none" or "payload" (the distal mass x1.5 at half time)"""
    checkpoints: str | None = None
    """directory with <method>/ checkpoints for learned and RL methods"""
    bandwidth: float = 5.0
    """closed-loop bandwidth of the error dynamics (rad/s)"""
    forgetting: float = 0.995
    """RLS forgetting factor"""
    seed: int | None = None
    """seed of episode 0 (default: per split, see SPLIT_SEEDS)"""
    n_jobs: int = 2
    """joblib worker processes"""
    backend: str = "joblib"
    """"joblib", "dask" or "serial\""""
    scheduler: str | None = None
    """Dask scheduler address (backend="dask")"""
    progress: bool = True
    """show a progress bar"""


def validate(cfg: EvaluateConfig) -> EvaluateConfig:
    """Every name checked before any work starts."""
    from tldr_gym.envs import env_class
    from tldr_gym.physics.parameters import check_split

    env_class(cfg.env_id)
    check_split(cfg.split)
    cfg.methods = check_methods(cfg.methods)
    check_scenario(cfg.scenario)
    if cfg.backend not in BACKENDS:
        raise ValueError(f"unknown backend {cfg.backend!r}; valid backends are {', '.join(BACKENDS)}")
    if cfg.backend == "dask" and not cfg.scheduler:
        raise ValueError("--backend dask needs --scheduler ADDRESS")
    if not (isinstance(cfg.episodes, int) and cfg.episodes >= 1):
        raise ValueError(f"episodes = {cfg.episodes!r} is invalid; valid range is integers >= 1")
    for k in ([cfg.shots] if cfg.shots is not None else []) + list(cfg.sweep):
        if not (isinstance(k, int) and 1 <= k < 1000):
            raise ValueError(f"shots = {k!r} is invalid; valid range is integers in [1, 999]")
    if not (cfg.bandwidth > 0):
        raise ValueError(f"bandwidth = {cfg.bandwidth!r} is invalid; valid range is (0, inf)")
    for m in cfg.methods:
        if m in LEARNED_METHODS or m in RL_METHODS:
            checkpoint_path(m, cfg.checkpoints)
    return cfg


def default_shots(env_id: str) -> int:
    from tldr_gym.envs import env_class

    return 2 * env_class(env_id).make_system(9.81).rank


def make_jobs(cfg: EvaluateConfig) -> list[EpisodeJob]:
    shots = cfg.shots if cfg.shots is not None else default_shots(cfg.env_id)
    base_seed = SPLIT_SEEDS[cfg.split] if cfg.seed is None else cfg.seed
    ckpt = str(Path(cfg.checkpoints).resolve()) if cfg.checkpoints else None
    jobs = []
    for m in cfg.methods:
        ks = [shots] + ([k for k in cfg.sweep if k != shots] if m in ADAPTIVE_METHODS else [])
        for k in ks:
            for i in range(cfg.episodes):
                jobs.append(EpisodeJob(cfg.env_id, cfg.split, m, i, base_seed + i, k, cfg.scenario,
                                       cfg.bandwidth, cfg.forgetting, ckpt, trace=(i == 0 and k == shots)))
    return jobs


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_suffix(path.suffix + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def _load_done(path: Path, job: EpisodeJob) -> dict[str, Any] | None:
    if not path.exists():
        return None
    try:
        r = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return r if r.get("job") == json.loads(json.dumps(job.key())) else None


def _run_parallel(jobs: Sequence[EpisodeJob], cfg: EvaluateConfig) -> Iterator[dict[str, Any]]:
    if not jobs:
        return
    if cfg.backend == "serial" or (cfg.backend == "joblib" and cfg.n_jobs == 1):
        for j in jobs:
            yield run_job(j)
    elif cfg.backend == "joblib":
        from joblib import Parallel, delayed

        yield from Parallel(n_jobs=cfg.n_jobs, return_as="generator_unordered")(delayed(run_job)(j) for j in jobs)
    else:
        from distributed import Client, as_completed

        with Client(cfg.scheduler) as client:
            futures = client.map(run_job, list(jobs), pure=False)
            for fut in as_completed(futures):
                yield fut.result()


def evaluate(cfg: EvaluateConfig) -> dict[str, Any]:
    """Run (or resume) a benchmark; writes ``tracking.json``, ``tracking.md`` and the plots."""
    from tqdm.auto import tqdm

    from tldr_gym.evaluation import report

    cfg = validate(cfg)
    out = Path(cfg.out)
    ep_dir = out / "episodes"
    ep_dir.mkdir(parents=True, exist_ok=True)
    _write_json(out / "config.json", asdict(cfg))
    jobs = make_jobs(cfg)
    results: list[dict[str, Any]] = []
    todo = []
    for j in jobs:
        done = _load_done(ep_dir / j.filename(), j)
        if done is not None:
            results.append(done)
        else:
            todo.append(j)
    by_key = {json.dumps(j.key(), sort_keys=True): j for j in todo}
    t0 = time.perf_counter()
    with tqdm(total=len(jobs), initial=len(results), desc=f"evaluate {cfg.env_id} {cfg.split}",
              disable=not cfg.progress, leave=False) as bar:
        for r in _run_parallel(todo, cfg):
            job = by_key[json.dumps(r["job"], sort_keys=True)]
            _write_json(ep_dir / job.filename(), r)
            results.append(r)
            bar.update(1)
    shots = cfg.shots if cfg.shots is not None else default_shots(cfg.env_id)
    main = sorted((r for r in results if r["shots"] == shots), key=lambda r: (cfg.methods.index(r["method"]), r["episode"]))
    summary = report.summarise(main, cfg.methods)
    doc = {
        "env": cfg.env_id,
        "split": cfg.split,
        "scenario": cfg.scenario,
        "shots": shots,
        "bandwidth": cfg.bandwidth,
        "results": [{k: v for k, v in r.items() if k not in ("trace", "job")} for r in main],
        "summary": summary,
        "ran": len(todo),
        "skipped": len(jobs) - len(todo),
        "wall_time": time.perf_counter() - t0,
    }
    title = f"{cfg.env_id}, {cfg.split} split, K = {shots}" + (", payload at half time" if cfg.scenario == "payload" else "")
    if cfg.sweep:
        sweep_rows = [r for r in results if r["method"] in ADAPTIVE_METHODS]
        doc["shots_sweep"] = report.sweep_summary(sweep_rows)
        report.plot_sweep(out / "shots_sweep.png", doc["shots_sweep"], f"{cfg.env_id} ({cfg.split})")
    _write_json(out / "tracking.json", doc)
    table = report.markdown_table(summary, title)
    if cfg.sweep:
        table += "\n\n| method | K | median RMSE after adaptation (rad) |\n|---|---:|---:|\n" + "\n".join(
            f"| {s['method']} | {s['shots']} | {s['median_rmse_after_adaptation']:.2e} |" for s in doc["shots_sweep"]
        )
    (out / "tracking.md").write_text(table + "\n")
    report.plot_traces(out / "tracking_error.png", main, 0.01, title)
    report.plot_distribution(out / "rmse_distribution.png", main, cfg.methods, title)
    doc["table"] = table
    return doc
