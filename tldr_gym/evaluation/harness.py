"""``tldr-gym evaluate``: every method on the same seeded episodes, resumable, in parallel.

Each episode is an :class:`~tldr_gym.evaluation.episode.EpisodeJob`. Its result is written to
``DIR/episodes/<method>_k<K>_<scenario>_ep<i>.json`` as soon as it completes (atomically), and a
rerun skips every episode whose file holds the same job: an interrupted sweep loses nothing.
The folder belongs to one configuration (:data:`IDENTITY_FIELDS`, and each method's checkpoint,
recorded in ``DIR/config.json``): a rerun with another is refused naming what differs, unless
``overwrite`` (``--overwrite``), which first deletes the folder's previous results
(:data:`EVALUATE_FILES`). Methods, episodes and shots-sweep values may be added on a rerun: each
episode's result is per method, K and episode, so the folder stays one configuration, extended.
Jobs run with joblib (processes on one machine) or on a Dask cluster (``backend="dask"``). With
``batch_size`` B, the episodes still to run are grouped by method, K and everything else but the
episode and its seed, and each group runs in batches of up to B episodes in lockstep
(:func:`~tldr_gym.evaluation.episode.run_batch`), one job per batch; each episode's file is
still written (as its batch completes) and read back per episode on a rerun.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tldr_gym.defaults import DEFAULTS, default_bandwidth, default_shots
from tldr_gym.evaluation.episode import EpisodeJob, batch_key, check_scenario, check_sensing, run_batch, run_job
from tldr_gym.policies.methods import (
    adaptive_methods,
    check_checkpoint,
    check_methods,
    checkpoint_digest,
    plugins,
)

BACKENDS = ("joblib", "dask", "serial")
#: seconds to wait for a Dask scheduler to answer, then for its first worker, before an error
SCHEDULER_TIMEOUT, WORKER_WAIT = 5.0, 60.0
#: episode i of a split uses seed SPLIT_SEEDS[split] + i (train tasks use other seeds)
SPLIT_SEEDS = {"train": 0, "test": 100_000, "ood": 200_000}


@dataclass
class EvaluateConfig:
    """One ``tldr-gym evaluate`` run (saved as ``DIR/config.json``)."""

    env_id: str
    """a registered env id"""
    methods: list[str]
    """methods to run (see :data:`tldr_gym.policies.methods.METHODS`)"""
    out: str
    """output directory"""
    episodes: int = 20
    """seeded episodes per method"""
    split: str = "test"
    """parameter split of the episodes"""
    shots: int | None = None
    """adaptation shots K (default K = r, r the env's true rank)"""
    sweep: list[int] = field(default_factory=list)
    """extra K values for the shots sweep (adaptive methods only)"""
    scenario: str = "none"
    """"none", "payload" (the distal mass x1.5 at half time), "friction" (Coulomb friction on every
    joint, a coefficient per episode) or "disturbance" (a smooth external torque)"""
    sensing: str = "ideal"
    """"ideal" (the exact state and transitions) or "realistic" (a 16-bit encoder, velocity noise,
    actuator gain error and noise; the policies see only what is measured)"""
    start_on_reference: bool = False
    """start every episode exactly on the reference (no initial error), to isolate the model from
    the start-up transient"""
    reference: str = "sinusoids"
    """the reference family: sinusoids (the training family), fast_sinusoids, min_jerk or chirp
    (motions never trained on)"""
    checkpoints: str | None = None
    """directory with <method>/ checkpoints for learned and RL methods"""
    bandwidth: float | None = None
    """closed-loop bandwidth of the error dynamics (rad/s); default: the sensing mode's, 5 in ideal
    sensing and 30 in realistic (tldr_gym.defaults.default_bandwidth)"""
    forgetting: float = DEFAULTS.forgetting
    """RLS forgetting factor in (0, 1]"""
    seed: int | None = None
    """seed of episode 0 (default: per split, see SPLIT_SEEDS)"""
    n_jobs: int = 2
    """joblib worker processes"""
    backend: str = "joblib"
    """"joblib", "dask" or "serial\""""
    scheduler: str | None = None
    """Dask scheduler address (backend="dask")"""
    scheduler_timeout: float = SCHEDULER_TIMEOUT
    """seconds to wait for the Dask scheduler to answer before an error"""
    worker_wait: float = WORKER_WAIT
    """seconds to wait for the Dask cluster to have a worker before an error"""
    progress: bool = True
    """show a progress bar"""
    batch_size: int | None = None
    """run up to this many episodes of the same method, K and scenario in lockstep as one job (a
    vector env and a batched policy); None: one job per episode"""
    overwrite: bool = False
    """replace the folder's previous results (of another configuration) on purpose: delete them
    first; without it a folder holding another configuration is refused"""


#: the fields of an evaluate run that define its results (``DIR/config.json`` records them): a
#: rerun into the folder with another value of one is refused (``overwrite`` replaces)
IDENTITY_FIELDS = (
    "env_id",
    "split",
    "shots",
    "scenario",
    "sensing",
    "start_on_reference",
    "reference",
    "bandwidth",
    "forgetting",
    "seed",
)
#: what evaluate writes into its folder: ``overwrite`` deletes these (and nothing else) first
EVALUATE_FILES = (
    "config.json",
    "tracking.json",
    "tracking.md",
    "tracking_error.png",
    "rmse_distribution.png",
    "shots_sweep.png",
    "episodes",
)


def _check_int(name: str, value: Any, low: int, high: int | None = None) -> int:
    ok = isinstance(value, int) and not isinstance(value, bool) and value >= low and (high is None or value <= high)
    if not ok:
        rng = f"integers in [{low}, {high}]" if high is not None else f"integers >= {low}"
        raise ValueError(f"{name} = {value!r} is invalid; valid range is {rng}")
    return value


def check_output_dir(out: str | Path) -> Path:
    """``out`` as a directory that can be created: no file in its place or above it."""
    path = Path(out)
    for parent in [path, *path.parents]:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"--out {out}: {parent} is a file, not a directory")
            break
    return path


def check_scheduler(address: str, timeout: float = 5.0) -> str:
    """A Dask scheduler address that answers (a clear error after ``timeout`` s, not a traceback or
    a hang): something listens there, and it replies to Dask's ``identity`` call in time (a port
    that accepts and never answers used to block ``distributed.Client()`` for good)."""
    import socket
    from urllib.parse import urlparse

    parsed = urlparse(address if "://" in address else f"tcp://{address}")
    if parsed.scheme not in ("tcp", "tls") or not parsed.hostname or not parsed.port:
        raise ValueError(f"--scheduler {address!r} is invalid; expected tcp://HOST:PORT")
    try:
        with socket.create_connection((parsed.hostname, parsed.port), timeout=timeout):
            pass
    except OSError as exc:
        raise ValueError(f"no Dask scheduler answers at {address} ({exc})") from None
    reply = _identity(address, timeout)
    if not (isinstance(reply, dict) and reply.get("type") == "Scheduler"):
        why = f"{type(reply).__name__}: {reply}" if isinstance(reply, BaseException) else f"it replied {reply!r:.80}"
        raise ValueError(f"no Dask scheduler answers at {address} within {timeout:g} s (it accepts connections; {why})")
    return address


def _identity(address: str, timeout: float) -> Any:
    """The reply of the Dask server at ``address`` to ``identity`` (or the exception), within
    ``timeout`` s: on an event loop of its own, in a thread (the caller may run a loop already)."""
    import asyncio
    import threading

    from distributed.comm import connect

    async def ask() -> Any:
        comm = await connect(address, timeout=timeout)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    result: list[Any] = [TimeoutError()]

    def run() -> None:
        try:
            result[0] = asyncio.run(asyncio.wait_for(ask(), timeout))
        except BaseException as exc:  # reported, not raised, by the caller
            result[0] = exc

    thread = threading.Thread(target=run, name="tldr-gym-dask-probe", daemon=True)
    thread.start()
    thread.join(timeout + 1.0)
    return result[0]


def validate(cfg: EvaluateConfig) -> EvaluateConfig:
    """Every name, number and checkpoint checked before any work starts."""
    from tldr_gym.envs import env_spec
    from tldr_gym.physics.parameters import check_split

    env_spec(cfg.env_id)
    check_split(cfg.split)
    cfg.methods = check_methods(cfg.methods)
    check_scenario(cfg.scenario)
    check_sensing(cfg.sensing)
    from tldr_gym.envs.reference import reference_family

    reference_family(cfg.reference, env_spec(cfg.env_id).default_reference)
    if cfg.backend not in BACKENDS:
        raise ValueError(f"unknown backend {cfg.backend!r}; valid backends are {', '.join(BACKENDS)}")
    if cfg.backend == "dask" and not cfg.scheduler:
        raise ValueError("--backend dask needs --scheduler ADDRESS")
    _check_int("episodes", cfg.episodes, 1)
    _check_int("jobs", cfg.n_jobs, 1)
    if cfg.batch_size is not None:
        _check_int("batch_size", cfg.batch_size, 1)
    for k in ([cfg.shots] if cfg.shots is not None else []) + list(cfg.sweep):
        _check_int("shots", k, 1, 999)
    if cfg.seed is not None:
        _check_int("seed", cfg.seed, 0, 2**31 - 1 - cfg.episodes)
    if cfg.bandwidth is not None and not (isinstance(cfg.bandwidth, (int, float)) and 0 < cfg.bandwidth < float("inf")):
        raise ValueError(f"bandwidth = {cfg.bandwidth!r} is invalid; valid range is (0, inf) rad/s, or None")
    if not (isinstance(cfg.forgetting, (int, float)) and 0 < cfg.forgetting <= 1):
        raise ValueError(f"forgetting = {cfg.forgetting!r} is invalid; valid range is (0, 1]")
    for name in ("scheduler_timeout", "worker_wait"):
        value = getattr(cfg, name)
        if not (isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value < float("inf")):
            raise ValueError(f"{name} = {value!r} is invalid; valid range is (0, inf) s")
    check_output_dir(cfg.out)
    for m in cfg.methods:
        check_checkpoint(m, cfg.env_id, cfg.checkpoints)
    if cfg.backend == "dask":
        check_scheduler(cfg.scheduler, cfg.scheduler_timeout)  # type: ignore[arg-type]
    return cfg


def episode_bandwidth(cfg: EvaluateConfig) -> float:
    """The bandwidth the episodes of ``cfg`` run at: its own, or its sensing mode's default."""
    return cfg.bandwidth if cfg.bandwidth is not None else default_bandwidth(cfg.sensing)


def main_shots(cfg: EvaluateConfig) -> int:
    from tldr_gym.envs import env_spec

    return cfg.shots if cfg.shots is not None else default_shots(env_spec(cfg.env_id).rank)


def episode_steps(env_id: str) -> int:
    """The step budget of one episode of ``env_id`` (its registered ``max_episode_steps``)."""
    from tldr_gym.envs import env_spec

    return int(env_spec(env_id).max_episode_steps or 1000)


def make_jobs(cfg: EvaluateConfig) -> list[EpisodeJob]:
    shots = main_shots(cfg)
    base_seed = SPLIT_SEEDS[cfg.split] if cfg.seed is None else cfg.seed
    adaptive = adaptive_methods()
    jobs = []
    for m in cfg.methods:
        path = check_checkpoint(m, cfg.env_id, cfg.checkpoints)
        ckpt = str(path.resolve()) if path is not None else None
        digest = checkpoint_digest(m, path)
        ks = [shots] + ([k for k in cfg.sweep if k != shots] if m in adaptive else [])
        for k in ks:
            for i in range(cfg.episodes):
                jobs.append(
                    EpisodeJob(
                        cfg.env_id,
                        cfg.split,
                        m,
                        i,
                        base_seed + i,
                        k,
                        scenario=cfg.scenario,
                        bandwidth=episode_bandwidth(cfg),
                        forgetting=cfg.forgetting,
                        checkpoint=ckpt,
                        checkpoint_sha256=digest,
                        start_on_reference=cfg.start_on_reference,
                        reference=cfg.reference,
                        sensing=cfg.sensing,
                        trace=(i == 0 and k == shots),
                    )
                )
    return jobs


def identity(config: dict[str, Any]) -> dict[str, Any]:
    """The :data:`IDENTITY_FIELDS` of an evaluate run's ``config.json`` content (fields an older
    folder lacks take their defaults; the default shots and seed resolved to their values)."""
    from tldr_gym.envs import env_spec

    d = {**asdict(EvaluateConfig(env_id="", methods=[], out="")), **config}
    if d["shots"] is None:
        try:
            d["shots"] = default_shots(env_spec(d["env_id"]).rank)
        except ValueError:
            pass
    if d["seed"] is None:
        d["seed"] = SPLIT_SEEDS.get(d["split"])
    if d["bandwidth"] is None:
        d["bandwidth"] = default_bandwidth(d["sensing"])
    return {k: d[k] for k in IDENTITY_FIELDS}


def claim_folder(out: Path, config: dict[str, Any], overwrite: bool, checkpoints_may_change: bool = False) -> None:
    """Check that ``out`` holds nothing of another configuration than ``config`` (the run's
    ``config.json`` content, with ``checkpoint_sha256``: each method's checkpoint digest), or, with
    ``overwrite``, delete its previous results. ``checkpoints_may_change``: a method whose
    checkpoint changed is not refused, its episodes rerun (the benchmark retrains models in place
    when their spec changes)."""
    from tldr_gym.outputs import HINT, check_same, clear, differences, present, read_json, refusal

    if overwrite:
        clear(out, EVALUATE_FILES)
        return
    held = read_json(out / "config.json")
    if held is None:
        if present(out, ("episodes", "tracking.json")):
            raise ValueError(f"--out {out} holds evaluate results without their config.json; {HINT}")
        return
    if not (isinstance(held, dict) and all(k in held for k in ("env_id", "split", "methods"))):
        raise ValueError(f"--out {out} holds a config.json that is not an evaluate run's; {HINT}")
    check_same(out, "an evaluation", identity(held), identity(config))
    if not checkpoints_may_change:
        h, w = held.get("checkpoint_sha256") or {}, config["checkpoint_sha256"]
        common = [m for m in w if m in h and h[m] is not None and w[m] is not None]
        diffs = differences({m: h[m] for m in common}, {m: w[m] for m in common}, "checkpoint_sha256.")
        if diffs:
            raise refusal(out, "an evaluation", diffs)


def _write_json(path: Path, data: Any) -> None:
    from tldr_gym.outputs import write_json

    write_json(path, data)


#: what a finished episode's file must hold to be reused
RESULT_KEYS = ("method", "episode", "seed", "rmse", "rmse_after_adaptation", "effort", "params", "shots", "job")
#: the metrics of an episode record that must be finite numbers >= 0 (root mean squares, a
#: largest absolute error)
FINITE_KEYS = ("rmse", "rmse_after_adaptation", "transient_rmse", "steady_rmse", "max_error", "effort")
#: the counters of an episode record: integers >= 0
COUNT_KEYS = ("fallbacks", "warnings", "steps")
#: what each of them must equal in the record's job
JOB_FIELDS = ("method", "episode", "seed", "shots", "scenario")


def record_digest(record: dict[str, Any]) -> str:
    """The SHA-256 of an episode record's content (its job included) without its ``digest``: the
    same for the record in memory and read back from its file (JSON keeps every float exactly)."""
    import hashlib

    body = {k: v for k, v in record.items() if k != "digest"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode("utf-8")).hexdigest()


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_record(r: Any, job: EpisodeJob) -> str | None:
    """Why the episode record ``r`` (read from a file) cannot be reused as ``job``'s result, or None
    when it can: its schema (keys, types, the metrics finite), its digest (:func:`record_digest`:
    a record changed since it was written) and that it is ``job``'s (:meth:`EpisodeJob.key` and the
    fields that repeat it). Once per file, not per step: this is what every reuse costs."""
    if not isinstance(r, dict):
        return "is not an episode result (not a JSON object)"
    missing = [k for k in (*RESULT_KEYS, *FINITE_KEYS, *COUNT_KEYS, "digest") if k not in r]
    if missing:
        return f"is not an episode result (no {', '.join(missing)})"
    if r["digest"] != record_digest(r):
        return "does not match its digest (changed since it was written)"
    bad = [k for k in FINITE_KEYS if not (_number(r[k]) and math.isfinite(r[k]) and r[k] >= 0)]
    bad += [k for k in COUNT_KEYS if not (isinstance(r[k], int) and not isinstance(r[k], bool) and r[k] >= 0)]
    bad += [k for k in ("torque_error", "rmse_after_change", "wall_time") if r.get(k) is not None and not _number(r[k])]
    bad += [k for k in ("adapted", "diverged") if not isinstance(r.get(k), bool)]
    if not (isinstance(r["params"], dict) and all(_number(v) for v in r["params"].values())):
        bad.append("params")
    if "trace" in r and not (isinstance(r["trace"], list) and all(_number(v) for v in r["trace"])):
        bad.append("trace")
    if bad:
        return f"holds invalid values ({', '.join(bad)})"
    key = json.loads(json.dumps(job.key()))
    if r["job"] != key:
        return "holds another job"
    wrong = [k for k in JOB_FIELDS if r.get(k) != key.get(k)]
    if wrong:
        return f"disagrees with its job ({', '.join(wrong)})"
    return None


def _set_aside(path: Path, why: str) -> None:
    n = 0
    while (target := path.with_name(f"{path.name}.corrupt{n}")).exists():
        n += 1
    os.replace(path, target)
    warnings.warn(
        f"episode file {path} {why}: moved to {target.name}, the episode reruns", RuntimeWarning, stacklevel=3
    )


def _load_done(path: Path, job: EpisodeJob, writable: bool = True) -> dict[str, Any] | None:
    """The finished result of ``job`` in ``path``, or None. A file that is unreadable or fails
    :func:`check_record` is set aside (renamed, named in a warning) so the episode reruns; one of
    another job (an older metrics version) is left to be replaced. In a read-only folder
    (``writable`` False) nothing is moved: the episode only counts as not done."""
    if not os.path.lexists(path):
        return None
    try:
        r = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        why: str | None = f"is unreadable ({type(exc).__name__})"
    else:
        why = check_record(r, job)
        if why == "holds another job":
            return None
    if why is None:
        return r  # type: ignore[no-any-return]
    if writable:
        _set_aside(path, why)
    else:
        warnings.warn(f"episode file {path} {why}: not reused", RuntimeWarning, stacklevel=2)
    return None


def _watch_parent(parent: int, interval: float = 1.0) -> None:
    """In a joblib (loky) worker: a daemon thread that ends the worker once ``parent`` (the
    evaluate process) is gone. A parent killed outright (``kill -9``, the OOM killer) cannot shut
    its workers down; without this they idle on for loky's 300 s timeout, a few hundred MB each,
    or go on running the episodes queued to them."""
    import threading

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(interval)
        os._exit(1)

    threading.Thread(target=watch, name="tldr-gym-parent-watch", daemon=True).start()


def shutdown_workers() -> None:
    """End joblib's reusable worker processes (they would otherwise idle on for minutes,
    a few hundred MB each, after an interrupted run)."""
    from joblib.externals.loky import get_reusable_executor

    get_reusable_executor().shutdown(wait=False, kill_workers=True)


def make_batches(jobs: Sequence[EpisodeJob], size: int) -> list[list[EpisodeJob]]:
    """``jobs`` grouped by everything but their episode, seed and trace
    (:func:`~tldr_gym.evaluation.episode.batch_key`), each group split into batches of at most
    ``size`` episodes, in the jobs' order."""
    groups: dict[str, list[EpisodeJob]] = {}
    for j in jobs:
        groups.setdefault(json.dumps(batch_key(j), sort_keys=True), []).append(j)
    return [g[i : i + size] for g in groups.values() for i in range(0, len(g), size)]


def _run_parallel(jobs: Sequence[Any], cfg: EvaluateConfig, run: Any = run_job) -> Iterator[Any]:
    """``run(job)`` for every job (an episode, or a batch of them), results as they complete."""
    if not jobs:
        return
    if cfg.backend == "serial" or (cfg.backend == "joblib" and cfg.n_jobs == 1):
        for j in jobs:
            yield run(j)
    elif cfg.backend == "joblib":
        from joblib import Parallel, delayed

        try:
            extra = plugins()  # a user's own methods and learners, for the worker processes
            yield from Parallel(
                n_jobs=cfg.n_jobs,
                return_as="generator_unordered",
                initializer=_watch_parent,
                initargs=(os.getpid(),),
            )(delayed(run)(j, extra) for j in jobs)
        finally:
            shutdown_workers()
    else:
        from distributed import as_completed

        with dask_client(cfg.scheduler, cfg.scheduler_timeout, cfg.worker_wait) as client:  # type: ignore[arg-type]
            futures = client.map(run, list(jobs), plugins=plugins(), pure=False)
            for fut in as_completed(futures):
                yield fut.result()


@contextlib.contextmanager
def dask_client(scheduler: str, timeout: float = SCHEDULER_TIMEOUT, worker_wait: float = WORKER_WAIT) -> Iterator[Any]:
    """A Dask client of ``scheduler`` with at least one worker: a scheduler that does not answer
    within ``timeout`` s, or has no worker after ``worker_wait`` s, is a ``ValueError`` naming it
    (not a hang)."""
    from distributed import Client

    check_scheduler(scheduler, timeout)
    try:
        client = Client(scheduler, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"no Dask scheduler answers at {scheduler} within {timeout:g} s ({exc})") from None
    with client:
        try:
            client.wait_for_workers(1, timeout=worker_wait)
        except TimeoutError:
            raise ValueError(
                f"the Dask scheduler at {scheduler} has no worker after {worker_wait:g} s; "
                "start workers (dask worker ADDRESS) or use --backend joblib"
            ) from None
        yield client


def _results(todo: Sequence[EpisodeJob], cfg: EvaluateConfig) -> Iterator[list[dict[str, Any]]]:
    """The results of ``todo``: per episode, or per batch with ``cfg.batch_size``."""
    if cfg.batch_size is None:
        for r in _run_parallel(todo, cfg):
            yield [r]
    else:
        yield from _run_parallel(make_batches(todo, cfg.batch_size), cfg, run_batch)


def evaluate(cfg: EvaluateConfig, checkpoints_may_change: bool = False) -> dict[str, Any]:
    """Run (or resume) a benchmark; writes ``tracking.json``, ``tracking.md`` and the plots.
    A folder holding another configuration is refused (:func:`claim_folder`; ``cfg.overwrite``
    replaces it)."""
    from tldr_gym.outputs import cannot_write, exclusive, plain, read_json, remove_stale_temporaries

    cfg = validate(cfg)
    jobs = make_jobs(cfg)
    out = Path(cfg.out)
    config = {**asdict(cfg), "checkpoint_sha256": {j.method: j.checkpoint_sha256 for j in jobs}}
    ep_dir = out / "episodes"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise cannot_write(out, exc) from None
    with exclusive(out, "evaluate", may_read_only=True) as writable:
        if not writable and cfg.overwrite:
            raise ValueError(f"--out {out} is read-only: --overwrite cannot delete its results; use another --out")
        claim_folder(out, config, cfg.overwrite, checkpoints_may_change)
        if writable:
            try:
                ep_dir.mkdir(exist_ok=True)
            except OSError as exc:
                raise cannot_write(out, exc) from None
            for folder in (out, ep_dir):
                remove_stale_temporaries(folder)
            if read_json(out / "config.json") != plain(config):
                _write_json(out / "config.json", config)
        results: list[dict[str, Any]] = []
        todo = []
        for j in jobs:
            done = _load_done(ep_dir / j.filename(), j, writable)
            if done is not None:
                results.append(done)
            else:
                todo.append(j)
        if todo and not writable:
            raise ValueError(
                f"--out {out} is read-only and {len(todo)} of its {len(jobs)} episodes are still to run; "
                "use a writable --out (a finished run is reported from a read-only folder)"
            )
        doc = _run_and_report(cfg, jobs, todo, results, writable)
    return doc


def _run_and_report(
    cfg: EvaluateConfig, jobs: list[EpisodeJob], todo: list[EpisodeJob], results: list[dict[str, Any]], writable: bool
) -> dict[str, Any]:
    """Run ``todo`` (the episodes of ``jobs`` not in ``results``), then summarise and, when the
    folder is ``writable``, write the report."""
    from tqdm.auto import tqdm

    from tldr_gym.evaluation import report
    from tldr_gym.outputs import cannot_write, write_text

    out = Path(cfg.out)
    ep_dir = out / "episodes"
    by_key = {json.dumps(j.key(), sort_keys=True): j for j in todo}
    t0 = time.perf_counter()
    steps = episode_steps(cfg.env_id)
    steps_ran = 0
    # the bar counts episode-steps (an episode that ends early counts its whole budget)
    with tqdm(
        total=len(jobs) * steps,
        initial=len(results) * steps,
        desc=f"evaluate {cfg.env_id} {cfg.split}",
        unit="step",
        unit_scale=True,
        disable=not cfg.progress,
        leave=False,
    ) as bar:
        for batch in _results(todo, cfg):
            for r in batch:
                job = by_key[json.dumps(r["job"], sort_keys=True)]
                r["digest"] = record_digest(r)
                _write_json(ep_dir / job.filename(), r)
                results.append(r)
                steps_ran += int(r["steps"])
            bar.update(len(batch) * steps)
    warned: dict[str, tuple[int, str | None]] = {}
    for r in results:
        if r.get("warnings"):
            n, first = warned.get(r["method"], (0, r.get("first_warning")))
            warned[r["method"]] = (n + r["warnings"], first)
    for method, (n, first) in warned.items():
        print(
            f"evaluate {cfg.env_id} {cfg.split}: {method} raised {n} RuntimeWarning(s) over its episodes "
            f"(counted per episode in tracking.json), e.g.: {first}",
            flush=True,
        )
    shots = main_shots(cfg)
    main = sorted(
        (r for r in results if r["shots"] == shots), key=lambda r: (cfg.methods.index(r["method"]), r["episode"])
    )
    summary = report.summarise(main, cfg.methods)
    doc: dict[str, Any] = {
        "env": cfg.env_id,
        "split": cfg.split,
        "scenario": cfg.scenario,
        "sensing": cfg.sensing,
        "reference": cfg.reference,
        "start_on_reference": cfg.start_on_reference,
        "shots": shots,
        "bandwidth": episode_bandwidth(cfg),
        "results": [{k: v for k, v in r.items() if k not in ("trace", "job", "digest")} for r in main],
        "summary": summary,
        "ran": len(todo),
        "steps_ran": steps_ran,
        "skipped": len(jobs) - len(todo),
        "wall_time": time.perf_counter() - t0,
    }
    title = (
        f"{cfg.env_id}, {cfg.split} split, K = {shots}"
        + (", payload at half time" if cfg.scenario == "payload" else "")
        + (f", {cfg.scenario}" if cfg.scenario in ("friction", "disturbance") else "")
        + (f", {cfg.sensing} sensing" if cfg.sensing != "ideal" else "")
        + (f", {cfg.reference} references" if cfg.reference != "sinusoids" else "")
        + (", starting on the reference" if cfg.start_on_reference else "")
    )
    if cfg.sweep:
        adaptive = adaptive_methods()
        sweep_rows = [r for r in results if r["method"] in adaptive]
        doc["shots_sweep"] = report.sweep_summary(sweep_rows)
    # the true model is the floor only where it knows everything that acts and sees the exact state
    oracle_is_floor = cfg.sensing == "ideal" and cfg.scenario != "disturbance"
    doc["below_the_oracle"] = report.below_the_oracle(summary) if oracle_is_floor else []
    table = report.markdown_table(summary, title)
    if doc["below_the_oracle"]:
        table += "\n\n" + "\n".join(f"> **check**: {line}" for line in doc["below_the_oracle"])
    if cfg.sweep:
        table += "\n\n| method | K | median RMSE after adaptation (rad) |\n|---|---:|---:|\n" + "\n".join(
            f"| {s['method']} | {s['shots']} | {s['median_rmse_after_adaptation']:.2e} |" for s in doc["shots_sweep"]
        )
    if writable:  # a finished run in a read-only folder is reported, nothing written
        _write_json(out / "tracking.json", doc)
        write_text(out / "tracking.md", table + "\n")
        try:
            if cfg.sweep:
                report.plot_sweep(out / "shots_sweep.png", doc["shots_sweep"], f"{cfg.env_id} ({cfg.split})")
            report.plot_traces(out / "tracking_error.png", main, 0.01, title)
            report.plot_distribution(out / "rmse_distribution.png", main, cfg.methods, title)
        except OSError as exc:
            raise cannot_write(out, exc, "a plot") from None
    doc["wrote"] = writable
    doc["table"] = table
    return doc
