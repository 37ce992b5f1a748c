"""Meta-training data collected from the envs: every learner learns from :class:`TaskData`,
never from an env (``tldr_gym.meta`` imports nothing from ``tldr_gym.envs``).

- :func:`closed_loop_tasks`: the suite's data, nominal computed torque tracking each train-split
  episode's reference under a small multisine perturbation, plus off-manifold copies labelled
  by MuJoCo's ``mj_inverse``, and (opt-in) designed states sampled over the operating box
  (:func:`designed_states`);
- :func:`env_tasks`: open-loop multisine rollouts;
- :func:`collect_training_data` / :func:`load_training_data`: one ``.npz`` per env and data spec.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tldr_gym.evaluation.loop import rollout
from tldr_gym.meta.interface import TaskData
from tldr_gym.meta.tasks import ROWS
from tldr_gym.physics import acrobot
from tldr_gym.physics.parameters import check_split
from tldr_gym.policies.policy import ControllerPolicy, PerturbedPolicy


@dataclass(frozen=True)
class Multisine:
    """An exciting open-loop policy: per actuated joint a sum of sinusoids with random
    frequencies and phases, its amplitude a fraction of the torque limit."""

    n_components: int = 5
    """sinusoids per joint"""
    min_frequency: float = 0.2
    """lowest frequency (Hz)"""
    max_frequency: float = 2.0
    """highest frequency (Hz)"""
    amplitude: float = 0.5
    """peak torque as a fraction of the limit"""

    def sample(self, rng: np.random.Generator, limits: np.ndarray):
        k = (len(limits), self.n_components)
        omega = 2 * np.pi * rng.uniform(self.min_frequency, self.max_frequency, size=k)
        phase = rng.uniform(0, 2 * np.pi, size=k)
        weights = rng.dirichlet(np.ones(self.n_components), size=len(limits))
        amp = self.amplitude * limits[:, None] * weights

        def torque(t: float) -> np.ndarray:
            return np.sum(amp * np.sin(omega * t + phase), axis=1)

        return torque


def env_tasks(
    env_id: str,
    n_tasks: int,
    steps_per_task: int,
    seed: int,
    split: str = "train",
    rows: str = "elbow",
    policy: Multisine | None = None,
) -> list[TaskData]:
    """Rollouts of a tldr-gym env under seeded multisine torques, one task per episode.

    ``x`` is ``info["model_input"]`` and ``y`` the joint torques (the Acrobot's elbow torque
    for ``rows="elbow"``, both rows, the passive one 0, for ``rows="both"``). Diverged
    transitions are skipped and the episode restarts with the same parameters. ``true_weights``
    matches ``y``: ``V*(x) w* = y`` with ``V*`` the env's system (or the elbow row of it).
    """
    from tldr_gym.envs import env_class

    cls = env_class(env_id)
    check_split(split)
    if rows not in ROWS:
        raise ValueError(f"rows must be one of {', '.join(ROWS)}, got {rows!r}")
    for name, v in (("n_tasks", n_tasks), ("steps_per_task", steps_per_task)):
        if not (isinstance(v, (int, np.integer)) and v >= 1):
            raise ValueError(f"{name} = {v!r} is invalid; valid range is integers >= 1")
    multisine = policy or Multisine()
    env = cls(split=split)
    elbow_only = rows == "elbow" and env_id.endswith("Acrobot-v0")
    elbow = acrobot(damping=True, gravity=env.gravity, rows="elbow") if elbow_only else None
    limits = np.asarray(env.torque_limits, dtype=np.float64)
    rng = np.random.default_rng(seed)
    tasks = []
    try:
        for t in range(n_tasks):
            episode_seed = int(rng.integers(2**31))
            torque = multisine.sample(rng, limits)
            # the torque signal runs on across restarts after a divergence
            open_loop = PerturbedPolicy(None, torque, limits, env.dt, continuous_clock=True)
            xs: list[np.ndarray] = []
            ys: list[np.ndarray] = []
            restarts, options = 0, None
            params: Any = None  # the task's parameters, set by its first rollout
            while len(xs) < steps_per_task:
                ep = rollout(
                    env,
                    open_loop,
                    seed=episode_seed,
                    options=options,
                    max_steps=steps_per_task - len(xs),
                    record=("model_input", "joint_torque"),
                )
                params = ep.params
                keep = ep.steps - int(ep.diverged)  # the diverged step's transition is not data
                xs.extend(ep["model_input"][:keep])
                y = ep["joint_torque"][:keep]
                ys.extend(y[:, 1:2] if elbow_only else y)
                if ep.diverged:
                    restarts += 1
                    if restarts > 10 * steps_per_task:
                        raise RuntimeError(f"{env_id}: the rollout of task {t} keeps diverging")
                    episode_seed, options = int(rng.integers(2**31)), {"params": params.as_dict()}
            w = elbow.weights(params) if elbow is not None else env.system.weights(params)
            tasks.append(TaskData(np.array(xs), np.array(ys), np.asarray(w, dtype=np.float64).copy(), params))
    finally:
        env.close()
    return tasks


@dataclass(frozen=True)
class TrainingDataSpec:
    """How one env's meta-training data are collected (the benchmark's and ``tldr-gym train --env``'s)."""

    n_tasks: int = 100
    """meta-training tasks (seeded rollouts of the train split)"""
    steps_per_task: int = 1000
    """transitions per rollout (a whole episode)"""
    subsample: int = 10
    """keep every n-th row of a task (its transitions, then their off-manifold copies: every
    n-th of each; neighbours at dt = 0.01 s are nearly collinear)"""
    source: str = "closed_loop"
    """"closed_loop" (nominal computed torque tracking the env's seeded references plus a small
    multisine torque perturbation: the states the controllers visit) or "multisine" (open-loop
    multisine torques, :func:`env_tasks`)"""
    perturbation: float = 0.05
    """closed-loop data: multisine perturbation amplitude as a fraction of the torque limits"""
    bandwidth: float = 10.0
    """closed-loop data: bandwidth of the nominal computed-torque controller that collects them
    (rad/s; stiffer than the evaluated controllers' default, so the data hug the references)"""
    off_manifold: float = 1.0
    """every recorded transition also gets a copy at a perturbed acceleration
    ``q'' + off_manifold * std(q'') * N(0, 1)`` labelled by MuJoCo's ``mj_inverse`` (every
    joint's torque; 0: none). On the acrobot the passive joint's torque is 0 in every real
    transition, so without them the passive row is unidentifiable and PFL cannot be solved;
    on every env they decorrelate the accelerations from the states (along a tracked sinusoid
    ``q''`` is nearly a linear function of ``q``), which the learned inertia needs."""
    rows: str = "both"
    """targets: every joint's torque ("both"; the acrobot's passive row is 0)"""
    seed: int = 0
    """seed of the parameter draws, references and perturbations"""
    friction: tuple[float, float] | None = None
    """Coulomb friction coefficient range (N m) of the env the data come from (the friction
    scenario's models; None: no friction)"""
    designed_states: int = 0
    """closed-loop data: per task, this many more states ``(q, q', q'')`` drawn uniformly over the
    operating box (``designed_angle``, ``designed_velocity``, ``designed_acceleration``) and
    labelled by MuJoCo's ``mj_inverse`` on that task's own model (with the task's friction when
    the env has it), as the paper's grids cover the whole input range; they are not subsampled.
    0: none (and the three box fields are left out of the spec's dict)"""
    designed_angle: float = math.pi
    """designed states: joint angles uniform in [-designed_angle, designed_angle] (rad)"""
    designed_velocity: float = 10.0
    """designed states: joint velocities uniform in [-designed_velocity, designed_velocity] (rad/s)"""
    designed_acceleration: float = 75.0
    """designed states: joint accelerations uniform in [-designed_acceleration,
    designed_acceleration] (rad/s^2)"""

    def __post_init__(self) -> None:
        check_designed(self.designed_states, self.designed_angle, self.designed_velocity, self.designed_acceleration)


#: the designed states' box: every reference family's peak velocity and acceleration on every env
#: and split, with a margin (measured with the oracle over 5 episodes per family: up to 9.1 rad/s
#: and 72 rad/s^2, the arm's fast sinusoids; angles within 1.7 rad); angles cover the whole circle
DESIGNED_BOX: dict[str, float] = {"designed_angle": math.pi, "designed_velocity": 10.0, "designed_acceleration": 75.0}
_DESIGNED_FIELDS = ("designed_states", *DESIGNED_BOX)


def check_designed(states: Any, angle: Any, velocity: Any, acceleration: Any) -> None:
    """Refuse a designed-states count that is not an integer >= 0 or a box bound that is not a
    finite number > 0 (the message names the value and the valid range)."""
    if not (isinstance(states, (int, np.integer)) and not isinstance(states, bool) and states >= 0):
        raise ValueError(f"designed_states = {states!r} is invalid; valid range is integers >= 0")
    for name, v, unit in (
        ("designed_angle", angle, "rad"),
        ("designed_velocity", velocity, "rad/s"),
        ("designed_acceleration", acceleration, "rad/s^2"),
    ):
        ok = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
        if not (ok and math.isfinite(v) and v > 0):
            raise ValueError(f"{name} = {v!r} is invalid; valid range is finite numbers in (0, inf) ({unit})")


#: Per-env departures from :class:`TrainingDataSpec`: the pendulum's three weights need fewer tasks.
ENV_DATA: dict[str, dict[str, Any]] = {"tldr_gym/Pendulum-v0": {"n_tasks": 40}}
#: ``--quick`` (a smoke test of the pipeline, not a benchmark)
QUICK_DATA: dict[str, Any] = {"n_tasks": 4, "steps_per_task": 60, "subsample": 1}


def data_spec(
    env_id: str,
    quick: bool = False,
    seed: int = 0,
    friction: tuple[float, float] | None = None,
    designed_states: int = 0,
    n_tasks: int | None = None,
) -> dict[str, Any]:
    """The data spec of ``env_id`` as a plain dict (what checkpoints and the data cache record);
    ``friction``: collected on the env with that Coulomb friction range (the friction scenario);
    ``designed_states``: that many designed states per task over :data:`DESIGNED_BOX` (at most 20
    with ``quick``; 0: none, and the spec is the one without them, key for key); ``n_tasks``: that
    many tasks instead of the env's (not with ``quick``)."""
    from dataclasses import asdict, replace

    from tldr_gym.envs import env_spec

    env_spec(env_id)
    check_designed(designed_states, *DESIGNED_BOX.values())
    designed: dict[str, Any] = {
        "designed_states": min(designed_states, 20) if quick else designed_states,
        **DESIGNED_BOX,
    }
    if n_tasks is not None and not quick:
        if not (isinstance(n_tasks, (int, np.integer)) and not isinstance(n_tasks, bool) and n_tasks >= 1):
            raise ValueError(f"n_tasks = {n_tasks!r} is invalid; valid range is integers >= 1")
        designed["n_tasks"] = int(n_tasks)
    env_data = QUICK_DATA if quick else ENV_DATA.get(env_id, {})
    spec = replace(TrainingDataSpec(seed=seed), **{**env_data, **designed})
    out = {"env_id": env_id, **asdict(spec)}
    if not out["off_manifold"]:
        out.pop("off_manifold")
    if friction is None:
        out.pop("friction")  # the spec (and so the checkpoints) of friction-free data stay as they were
    else:
        out["friction"] = [float(f) for f in friction]
    if not designed_states:
        for k in _DESIGNED_FIELDS:  # the specs without designed states stay as they were
            out.pop(k)
    return out


def collect_training_data(spec: dict[str, Any], path: str) -> dict[str, Any]:
    """Collect one env's meta-training tasks once (a joblib job) and save them as ``.npz``:
    every learner of the env trains on the same file. Reused when ``spec`` is unchanged."""
    from tldr_gym.outputs import clean_temporaries, write_text

    target = Path(path)
    spec_file = target.with_suffix(".json")
    clean_temporaries(target.parent)
    if target.exists() and spec_file.exists() and json.loads(spec_file.read_text()) == json.loads(json.dumps(spec)):
        problem = _cache_problem(target, spec)
        if problem is None:
            return {"env_id": spec["env_id"], "method": "data", "wall_time": 0.0}
        aside = target.with_name(f"{target.name}.corrupt")
        os.replace(target, aside)
        spec_file.unlink()
        warnings.warn(
            f"the training-data cache {target} is unreadable ({problem}): set aside as {aside}, recollecting it",
            RuntimeWarning,
            stacklevel=2,
        )
    t0 = time.perf_counter()
    n_designed = int(spec.get("designed_states", 0))
    if spec["source"] == "closed_loop":
        box = {k: spec[k] for k in DESIGNED_BOX} if n_designed else {}
        tasks = closed_loop_tasks(
            spec["env_id"],
            spec["n_tasks"],
            spec["steps_per_task"],
            spec["seed"],
            spec["perturbation"],
            spec.get("off_manifold", 0.0),
            spec["bandwidth"],
            spec.get("friction"),
            designed=n_designed,
            **box,
        )
    else:
        if n_designed:
            raise ValueError(f"designed_states = {n_designed} needs source 'closed_loop', got {spec['source']!r}")
        tasks = env_tasks(
            spec["env_id"], spec["n_tasks"], spec["steps_per_task"], spec["seed"], split="train", rows=spec["rows"]
        )
    k = spec["subsample"]
    arrays: dict[str, Any] = {}
    for i, t in enumerate(tasks):
        # the designed states (the last n_designed rows) are independent draws: all are kept
        x, y = t.x[: len(t.x) - n_designed], t.y[: len(t.y) - n_designed]
        dx, dy = t.x[len(t.x) - n_designed :], t.y[len(t.y) - n_designed :]
        arrays[f"x{i}"] = np.concatenate([x[::k], dx]) if n_designed else x[::k]
        arrays[f"y{i}"] = np.concatenate([y[::k], dy]) if n_designed else y[::k]
        arrays[f"w{i}"] = t.true_weights
    target.parent.mkdir(parents=True, exist_ok=True)
    spec_file.unlink(missing_ok=True)  # the spec names the data beside it: never an old spec on new data
    tmp = target.with_name(f".{target.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    write_text(spec_file, json.dumps(spec, indent=1))
    return {"env_id": spec["env_id"], "method": "data", "wall_time": time.perf_counter() - t0}


def _read_tasks(path: Path) -> list:
    with np.load(path) as f:
        n = sum(1 for key in f.files if key.startswith("x"))
        return [TaskData(f[f"x{i}"], f[f"y{i}"], f[f"w{i}"]) for i in range(n)]


#: what a damaged ``.npz`` raises when it is read
_NPZ_ERRORS = (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile, zlib.error)


def _cache_problem(path: Path, spec: dict[str, Any]) -> str | None:
    """Why the cache ``path`` of ``spec`` cannot be used (None: it can): read in full once (the
    zip members' CRCs checked), its task count and arrays' shapes checked."""
    try:
        tasks = _read_tasks(path)
    except _NPZ_ERRORS as exc:
        return f"{type(exc).__name__}: {exc}"
    if len(tasks) != spec["n_tasks"]:
        return f"it holds {len(tasks)} tasks, its spec {spec['n_tasks']}"
    for i, t in enumerate(tasks):
        if not (t.x.ndim == 2 and t.y.ndim == 2 and len(t.x) == len(t.y) and len(t.x) > 0):
            return f"task {i} has inputs {t.x.shape} and targets {t.y.shape}"
        if not (np.all(np.isfinite(t.x)) and np.all(np.isfinite(t.y))):
            return f"task {i} holds NaN or inf"
    return None


def load_training_data(path: str | Path) -> list:
    """The tasks :func:`collect_training_data` saved in ``path`` (``ValueError`` naming the file
    when it is damaged)."""
    try:
        return _read_tasks(Path(path))
    except _NPZ_ERRORS as exc:
        raise ValueError(
            f"the training-data cache {path} is unreadable ({type(exc).__name__}: {exc}); delete it to recollect"
        ) from None


def closed_loop_tasks(
    env_id: str,
    n_tasks: int,
    steps_per_task: int,
    seed: int,
    perturbation: float = 0.05,
    off_manifold: float = 0.0,
    bandwidth: float = 10.0,
    friction: Any = None,
    *,
    designed: int = 0,
    designed_angle: float = DESIGNED_BOX["designed_angle"],
    designed_velocity: float = DESIGNED_BOX["designed_velocity"],
    designed_acceleration: float = DESIGNED_BOX["designed_acceleration"],
) -> list:
    """Training tasks from the control regime: the nominal computed-torque controller tracks each
    train-split episode's seeded reference while a multisine torque of ``perturbation`` x the
    limits excites the dynamics (the controller at ``bandwidth`` rad/s). ``x`` = ``info["model_input"]``,
    ``y`` = ``info["joint_torque"]``
    (both rows; the acrobot's passive row is 0), ``true_weights`` the env's.

    ``off_manifold > 0`` appends, per task, the same states at accelerations perturbed by
    ``off_manifold`` x the task's acceleration spread, labelled by :func:`off_manifold_labels`.
    ``friction``: the env's Coulomb friction range (the labels stay actuator torques: what the
    actuators apply, friction included in what they overcome).

    ``designed > 0`` appends, per task, that many states drawn by :func:`designed_states` over the
    box ``designed_angle`` / ``designed_velocity`` / ``designed_acceleration`` and labelled on the
    task's model, from a stream of their own (seeded by ``seed``), so the closed-loop rows are
    the same with or without them."""
    import gymnasium as gym

    import tldr_gym  # noqa: F401
    from tldr_gym.controllers.baselines import classical_controller
    from tldr_gym.envs import TrackingEnv

    kwargs: dict[str, Any] = {"friction": tuple(friction)} if friction is not None else {}
    env = gym.make(env_id, split="train", **kwargs)
    base = env.unwrapped
    assert isinstance(base, TrackingEnv)  # a tldr-gym env
    nominal = ControllerPolicy(classical_controller("nominal", env, bandwidth=bandwidth))
    limits = np.asarray(base.torque_limits, dtype=np.float64)
    check_designed(designed, designed_angle, designed_velocity, designed_acceleration)
    rng = np.random.default_rng(seed)
    designed_rng = np.random.default_rng([seed, DESIGNED_STREAM])
    tasks = []
    for _ in range(n_tasks):
        episode_seed = int(rng.integers(2**31))
        torque = Multisine(amplitude=perturbation).sample(rng, limits)
        ep = rollout(
            env,
            PerturbedPolicy(nominal, torque, limits, base.dt),
            seed=episode_seed,
            max_steps=steps_per_task,
            record=("model_input", "joint_torque"),
        )
        keep = ep.steps - int(ep.diverged)  # the diverged step's transition is not data
        x, y = ep["model_input"][:keep], ep["joint_torque"][:keep]
        if off_manifold > 0:
            coef = base.friction_coef.copy() if friction is not None else None
            xp, yp = off_manifold_labels(base, x, off_manifold, rng, coef)
            # two equal blocks: every k-th row keeps both kinds evenly for any k
            x, y = np.concatenate([x, xp]), np.concatenate([y, yp])
        if designed > 0:
            coef = base.friction_coef.copy() if friction is not None else None
            box = (designed_angle, designed_velocity, designed_acceleration)
            xd, yd = designed_states(base, designed, box, designed_rng, coef)
            x, y = np.concatenate([x, xd]), np.concatenate([y, yd])
        tasks.append(TaskData(x, y, np.asarray(base.true_weights).copy(), ep.params))
    env.close()
    return tasks


#: the designed states' random stream: ``default_rng([seed, DESIGNED_STREAM])``
DESIGNED_STREAM = 12


def designed_states(
    env: Any, n: int, box: tuple[float, float, float], rng: np.random.Generator, friction: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` model inputs ``x`` (n, 4 n_dof) at states ``(q, q', q'')`` drawn uniformly over
    ``box`` = (angle, velocity, acceleration) half-widths (rad, rad/s, rad/s^2), every joint
    independently, and their labels ``y`` (n, n_dof): MuJoCo's ``mj_inverse`` on the env's current
    model (every joint, the passive ones too); with ``friction`` coefficients (n_dof,), the actuator
    torques (the rigid-body force plus what overcomes friction), as :func:`off_manifold_labels`."""
    check_designed(n, *box)
    k = env.n_dof
    angle, velocity, acceleration = box
    q = rng.uniform(-angle, angle, size=(n, k))
    qd = rng.uniform(-velocity, velocity, size=(n, k))
    qdd = rng.uniform(-acceleration, acceleration, size=(n, k))
    return np.concatenate([np.sin(q), np.cos(q), qd, qdd], axis=1), _inverse_labels(env, q, qd, qdd, friction)


def _inverse_labels(env: Any, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, friction: Any) -> np.ndarray:
    """(N, n_dof): MuJoCo's ``mj_inverse`` at the states ``(q, q', q'')`` on the env's current
    model (every joint, the passive ones too); with ``friction`` coefficients (n_dof,), the actuator
    torques: the rigid-body force plus what overcomes friction."""
    import mujoco

    from tldr_gym.envs.simulation import inverse_dynamics

    scratch = mujoco.MjData(env.model)
    y = np.array([inverse_dynamics(env.model, scratch, a, b, c) for a, b, c in zip(q, qd, qdd)])
    y = y.reshape(len(q), env.n_dof)
    if friction is not None:
        from tldr_gym.envs.scenarios import friction_torque

        y = y - friction_torque(qd, friction)
    return y


def off_manifold_labels(env: Any, x: Any, scale: float, rng: Any, friction: Any = None) -> tuple[Any, Any]:
    """The states of model inputs ``x`` (N, 4n) at accelerations perturbed by ``scale`` x their
    per-joint standard deviation, and the generalised forces MuJoCo's ``mj_inverse`` gives there
    (every joint, the passive ones too) at the env's current parameters; with ``friction``
    coefficients (n,), the actuator torques: the rigid-body force plus what overcomes friction."""
    n = env.n_dof
    q = np.arctan2(x[:, :n], x[:, n : 2 * n])
    qd, qdd = x[:, 2 * n : 3 * n], x[:, 3 * n :]
    qdd_new = qdd + scale * qdd.std(axis=0) * rng.standard_normal(qdd.shape)
    return np.concatenate([x[:, : 3 * n], qdd_new], axis=1), _inverse_labels(env, q, qd, qdd_new, friction)
