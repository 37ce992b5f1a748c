"""The benchmark methods' registry: every method is a name, what it needs and how its policy is built.

================== ============== =====================================================================
method             needs          policy
================== ============== =====================================================================
``oracle``         ground truth   computed torque / PFL with the true model (the episode's true weights)
``nominal``        nothing        the true features at the training-mean parameters, never adapted
``pd``             nothing        PD alone
``regressor``      nothing        true regressor ``V*`` + least squares after K shots + RLS with forgetting
``tldr``           checkpoint     learned NumPy features ``V(x; theta)``, prior = mean training weights,
                                  least squares after K shots + RLS with forgetting
``maml``           checkpoint     meta-initialisation, gradient steps after K shots (and every 100 steps)
``anil``           checkpoint     as MAML, head-only steps
``coda``           checkpoint     mean context, context gradient steps after K shots
``sac``/``ppo``    checkpoint     a stable-baselines3 policy trained by ``tldr-gym train-rl``: it sees the
                                  reference, the tracking errors and its last 8 transitions (states,
                                  accelerations, torques); shipped for ``ppo``
``sac-residual``   checkpoint     the same observation; the nominal computed torque plus a correction
``ppo-residual``                  bounded by 5 % of the torque limit (:mod:`tldr_gym.policies.rl`);
                                  shipped for ``ppo-residual``
``random``         nothing        uniform random torques (a floor, not in the suite)
================== ============== =====================================================================

Every registered meta-learner (:func:`tldr_gym.meta.registry.learner_names`) is a method of the
same name: a task-linear learner (:class:`tldr_gym.meta.base.TaskLinearLearner`) is adapted by
least squares + RLS, any other by its own ``adapt``. A new method is one :func:`register_method`
call; the CLI's choices, the argument checks and the harness read this registry.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tldr_gym.defaults import DEFAULTS
from tldr_gym.envs import TrackingEnvSpec, env_spec_of
from tldr_gym.policies.policy import BasePolicy, ControllerPolicy, Policy, RandomPolicy

if TYPE_CHECKING:
    from tldr_gym.policies.batched import BatchedPolicy

__all__ = [
    "BasePolicy",
    "MethodContext",
    "MethodSpec",
    "batched_policy",
    "check_methods",
    "get_method",
    "make_policy",
    "method_names",
    "register_method",
    "unregister_method",
]

NEEDS = ("nothing", "ground_truth", "checkpoint")
#: the order methods are listed and tabulated in
GROUPS = ("classical", "learned", "rl", "other")


@dataclass(frozen=True)
class MethodContext:
    """What a method's policy is built from."""

    env: Any
    """the (wrapped) tldr-gym env the policy will act in"""
    spec: TrackingEnvSpec
    """its registry spec"""
    shots: int
    """adaptation shots K"""
    bandwidth: float | None = None
    """error-dynamics bandwidth (rad/s); None: the env's sensing mode's (5 ideal, 30 realistic)"""
    forgetting: float = DEFAULTS.forgetting
    """RLS forgetting factor"""
    checkpoint: Path | None = None
    """the method's checkpoint directory (methods that need one)"""
    seed: int = 0
    """seed of a stochastic policy"""
    score_model: bool = False
    """a model-based policy also scores its model's torque predictions after the K shots
    (``diagnostics()["torque_error"]``)"""
    noise_var: float | None = None
    """a floor on the least-squares models' torque-noise variance (realistic sensing's; None: each
    model's own)"""

    @property
    def score_from(self) -> int | None:
        return self.shots if self.score_model else None


@dataclass(frozen=True)
class MethodSpec:
    """A registered benchmark method."""

    name: str
    build: Callable[[MethodContext], Policy]
    """the policy for one env (reset per episode by the rollout loop)"""
    needs: str = "nothing"
    """"nothing", "ground_truth" (reads the env's true model) or "checkpoint" """
    adaptive: bool = False
    """adapts after K shots (the shots sweep runs it at every K)"""
    group: str = "other"
    """"classical", "learned", "rl" or "other": where it is listed"""
    description: str = ""
    check_checkpoint: Callable[[Path, TrackingEnvSpec], None] | None = None
    """raises ValueError when the checkpoint directory does not hold this method for this env"""
    checkpoint_files: tuple[str, ...] = ()
    """files of the checkpoint directory that determine its results (their checksums make the
    episodes' identity)"""

    def __post_init__(self) -> None:
        if self.needs not in NEEDS:
            raise ValueError(f"method {self.name!r}: needs = {self.needs!r} is invalid; valid values are {NEEDS}")
        if self.group not in GROUPS:
            raise ValueError(f"method {self.name!r}: group = {self.group!r} is invalid; valid groups are {GROUPS}")


_METHODS: dict[str, MethodSpec] = {}


def register_method(spec: MethodSpec) -> MethodSpec:
    """Add a method to the registry (a name already taken raises)."""
    if not isinstance(spec, MethodSpec):
        raise ValueError(f"register_method needs a MethodSpec, got {type(spec).__name__}")
    if spec.name in _METHODS:
        raise ValueError(f"method {spec.name!r} is already registered")
    _METHODS[spec.name] = spec
    return spec


def unregister_method(name: str) -> None:
    """Remove a registered method (tests and plug-ins that clean up after themselves)."""
    get_method(name)
    del _METHODS[name]


def _sync_learners() -> None:
    """Every registered meta-learner is a method of its name (and an unregistered one is gone)."""
    from tldr_gym.meta.registry import learner_names

    learners = learner_names()
    for name in learners:
        if name not in _METHODS:
            _METHODS[name] = learned_method(name)
    for name in [m for m, spec in _METHODS.items() if spec.group == "learned" and m not in learners]:
        del _METHODS[name]


def method_names() -> tuple[str, ...]:
    """Every registered method: classical, learned, RL, then the others, each in registration order."""
    _sync_learners()
    return tuple(sorted(_METHODS, key=lambda m: GROUPS.index(_METHODS[m].group)))


def methods_in(*groups: str) -> tuple[str, ...]:
    return tuple(m for m in method_names() if _METHODS[m].group in groups)


def adaptive_methods() -> tuple[str, ...]:
    return tuple(m for m in method_names() if _METHODS[m].adaptive)


def get_method(name: str) -> MethodSpec:
    names = method_names()
    if name not in _METHODS:
        raise ValueError(f"unknown method {name!r}; valid methods are {', '.join(names)}")
    return _METHODS[name]


def check_methods(methods: list[str] | tuple[str, ...]) -> list[str]:
    names = method_names()
    methods = list(methods)
    if not methods:
        raise ValueError(f"no methods given; valid methods are {', '.join(names)}")
    bad = [m for m in methods if m not in names]
    if bad:
        raise ValueError(f"unknown method(s) {bad}; valid methods are {', '.join(names)}")
    return list(dict.fromkeys(methods))


# -- checkpoints ---------------------------------------------------------------------------------
#: ``--checkpoints pretrained`` (or ``--checkpoint pretrained``): the models shipped in the package
PRETRAINED = "pretrained"


def checkpoint_dir(
    method: str, env_id: str, checkpoints: str | Path | None = None, checkpoint: str | Path | None = None
) -> Path:
    """The checkpoint directory of ``method``: ``checkpoint`` if given, else ``<checkpoints>/<method>``;
    either may be ``"pretrained"``, the package's own model of ``method`` for ``env_id``."""
    from tldr_gym import pretrained

    if checkpoint is None:
        if checkpoints is None:
            raise ValueError(
                f"method {method!r} needs --checkpoints DIR holding {method}/ (or --checkpoints "
                f"{PRETRAINED}: the models shipped with tldr-gym)"
            )
        if str(checkpoints) == PRETRAINED:
            return pretrained.path(env_id, method)
        checkpoint = Path(checkpoints) / method
    if str(checkpoint) == PRETRAINED:
        return pretrained.path(env_id, method)
    return Path(checkpoint)


def check_checkpoint(
    method: str, env_id: str, checkpoints: str | Path | None = None, checkpoint: str | Path | None = None
) -> Path | None:
    """Where ``method``'s checkpoint for ``env_id`` is, validated before any work (None when
    the method needs none). A missing checkpoint, another method's or another env's raises."""
    from tldr_gym.envs import env_spec

    spec = get_method(method)
    if spec.needs != "checkpoint":
        return None
    path = checkpoint_dir(method, env_id, checkpoints, checkpoint)
    if not path.is_dir():
        parent = Path(checkpoints) if checkpoint is None and checkpoints is not None else None
        where = (
            f"the checkpoints folder {parent} does not exist"
            if parent is not None and not parent.is_dir()
            else f"the checkpoint folder {path} does not exist"
        )
        train = "tldr-gym train-rl" if spec.group == "rl" else f"tldr-gym train --env {env_id} --method {method}"
        raise ValueError(
            f"method {method!r}: {where}; train it there ({train} --out {path}) or use the shipped models "
            f"(--checkpoints {PRETRAINED})"
        )
    missing = [f for f in spec.checkpoint_files if not (path / f).is_file()]
    if missing:
        raise ValueError(
            f"method {method!r}: no checkpoint at {path}" + (f" (missing {', '.join(missing)})" if missing else "")
        )
    if spec.check_checkpoint is not None:
        spec.check_checkpoint(path, env_spec(env_id))
    return path


def checkpoint_digest(method: str, path: str | Path | None) -> str | None:
    """sha256 over the files that determine ``method``'s results: a changed checkpoint is a new job."""
    if path is None:
        return None
    h = hashlib.sha256()
    for name in get_method(method).checkpoint_files:
        f = Path(path) / name
        h.update(name.encode() + b"\0")
        h.update(f.read_bytes() if f.is_file() else b"<missing>")
    return h.hexdigest()


# -- the built-in methods ------------------------------------------------------------------------
def _classical(method: str) -> Callable[[MethodContext], Policy]:
    def build(ctx: MethodContext) -> Policy:
        from tldr_gym.controllers.baselines import classical_controller

        return ControllerPolicy(
            classical_controller(
                method,
                ctx.env,
                shots=ctx.shots,
                forgetting=ctx.forgetting,
                bandwidth=ctx.bandwidth,
                noise_var=ctx.noise_var,
            ),
            score_from=ctx.score_from,
        )

    return build


register_method(
    MethodSpec(
        "oracle",
        _classical("oracle"),
        needs="ground_truth",
        group="classical",
        description="computed torque / PFL with the true model",
    )
)
register_method(
    MethodSpec(
        "nominal",
        _classical("nominal"),
        group="classical",
        description="the true features at the training-mean parameters, never adapted",
    )
)
register_method(MethodSpec("pd", _classical("pd"), group="classical", description="PD alone"))
register_method(
    MethodSpec(
        "regressor",
        _classical("regressor"),
        adaptive=True,
        group="classical",
        description="true regressor V*, least squares after K shots, then RLS",
    )
)
register_method(
    MethodSpec(
        "regressor-friction",
        _classical("regressor-friction"),
        adaptive=True,
        group="classical",
        description="the true regressor plus a Coulomb column per joint, adapted as the regressor",
    )
)


def _load_learner(path: Path, method: str, env_id: str) -> Any:
    from tldr_gym.meta import load

    return load(path, method=method, env_id=env_id)


def _check_learner_checkpoint(method: str) -> Callable[[Path, TrackingEnvSpec], None]:
    def check(path: Path, spec: TrackingEnvSpec) -> None:
        from tldr_gym.meta import checkpoint_info

        info = checkpoint_info(path)
        if info.get("method") != method:
            raise ValueError(f"checkpoint {path} holds method {info.get('method')!r}, asked for {method!r}")
        env_id = (info.get("metadata") or {}).get("env_id")
        if env_id is None:
            raise ValueError(
                f"checkpoint {path} records no env (metadata env_id); it cannot be checked against "
                f"{spec.id}: train it with tldr-gym train --env"
            )
        if env_id != spec.id:
            raise ValueError(f"checkpoint {path} was trained for env {env_id!r}, asked for {spec.id!r}")
        dims = (info.get("input_dim"), info.get("n_outputs"))
        if dims != (spec.input_dim, spec.n_outputs):
            raise ValueError(
                f"checkpoint {path} models inputs/outputs {dims}, {spec.id} needs {(spec.input_dim, spec.n_outputs)}"
            )

    return check


def learned_method(name: str) -> MethodSpec:
    """The benchmark method of the registered meta-learner ``name``."""

    def build(ctx: MethodContext) -> Policy:
        from tldr_gym.controllers.baselines import make_controller
        from tldr_gym.controllers.estimation import realistic_learning, realistic_noise_var
        from tldr_gym.controllers.learned import online_model

        assert ctx.checkpoint is not None
        learner = _load_learner(ctx.checkpoint, name, ctx.spec.id)
        noise_var = realistic_noise_var(ctx.env, ctx.noise_var)
        model = online_model(learner, ctx.shots, ctx.forgetting, noise_var, **realistic_learning(ctx.env))
        return ControllerPolicy(make_controller(ctx.env, model, ctx.bandwidth), score_from=ctx.score_from)

    return MethodSpec(
        name,
        build,
        needs="checkpoint",
        adaptive=True,
        group="learned",
        description=f"the meta-learner {name!r}, adapted online after K shots",
        check_checkpoint=_check_learner_checkpoint(name),
        checkpoint_files=("config.json", "model.safetensors"),
    )


def _rl(method: str) -> MethodSpec:
    def build(ctx: MethodContext) -> Policy:
        from tldr_gym.policies.rl import HistoryRLPolicy
        from tldr_gym.policies.rl_checkpoints import load_policy

        assert ctx.checkpoint is not None
        model, interface = load_policy(ctx.checkpoint, ctx.env, method)
        return HistoryRLPolicy(model, interface, ctx.env)

    def check(path: Path, spec: TrackingEnvSpec) -> None:
        from tldr_gym.policies.rl_checkpoints import check_rl_checkpoint

        check_rl_checkpoint(path, method, spec.id)

    algo, _, residual = method.partition("-")
    what = "a bounded correction of the nominal computed torque" if residual else "the torque"
    return MethodSpec(
        method,
        build,
        needs="checkpoint",
        group="rl",
        description=f"a stable-baselines3 {algo.upper()} policy (tldr-gym train-rl) seeing the reference and "
        f"its last transitions; its action is {what}",
        check_checkpoint=check,
        checkpoint_files=("config.json", "policy.safetensors"),
    )


for _method in ("sac", "sac-residual", "ppo", "ppo-residual"):
    register_method(_rl(_method))
register_method(
    MethodSpec(
        "random",
        lambda ctx: RandomPolicy(np.asarray(ctx.spec.torque_limits), ctx.seed),
        description="uniform random torques within the limits",
    )
)


@dataclass(frozen=True)
class Plugins:
    """The methods and learners registered outside the package (a user's own), shipped with each
    job so that worker processes, which import only the package, know them too."""

    methods: tuple[MethodSpec, ...] = ()
    learners: tuple[Any, ...] = ()

    def install(self) -> None:
        """Register what this process does not know yet."""
        from tldr_gym.meta.registry import learner_names, register_learner

        known = learner_names()
        for spec in self.learners:
            if spec.name not in known:
                register_learner(spec)
        for method in self.methods:
            if method.name not in _METHODS:
                register_method(method)


def plugins() -> Plugins:
    """A snapshot of the user-registered methods and learners (see :class:`Plugins`)."""
    from tldr_gym.meta.registry import get_learner, learner_names

    method_names()
    own = [m for m in _METHODS.values() if m.group != "learned" and not m.build.__module__.startswith("tldr_gym.")]
    learners = [get_learner(n) for n in learner_names()]
    return Plugins(tuple(own), tuple(s for s in learners if not s.learner_cls.__module__.startswith("tldr_gym.")))


def make_policy(
    method: str,
    env: Any,
    shots: int | None = None,
    checkpoints: str | Path | None = None,
    bandwidth: float | None = None,
    forgetting: float = DEFAULTS.forgetting,
    checkpoint: str | Path | None = None,
    seed: int = 0,
    score_model: bool = False,
    noise_var: float | None = None,
) -> Policy:
    """The policy of ``method`` for ``env`` (a registered tldr-gym env, wrapped or not).

    Methods that need a checkpoint load ``checkpoint`` (that method's own directory) if given,
    else ``<checkpoints>/<method>``; it is validated against the method and the env first.
    ``shots`` defaults to K = r; ``noise_var`` floors the least-squares models' noise variance
    (what realistic sensing sets); ``bandwidth`` defaults to the env's sensing mode's
    (:func:`~tldr_gym.defaults.default_bandwidth`: 5 rad/s ideal, 30 realistic).
    """
    from tldr_gym.defaults import default_shots

    spec = get_method(method)
    env_spec = env_spec_of(env)
    path = check_checkpoint(method, env_spec.id, checkpoints, checkpoint)
    k = shots if shots is not None else default_shots(env_spec.rank)
    ctx = MethodContext(env, env_spec, k, bandwidth, forgetting, path, seed, score_model, noise_var)
    return spec.build(ctx)


def batched_policy(
    method: str,
    vector_env: Any,
    shots: int | None = None,
    checkpoints: str | Path | None = None,
    bandwidth: float | None = None,
    forgetting: float = DEFAULTS.forgetting,
    checkpoint: str | Path | None = None,
    seed: int | Sequence[int] = 0,
    score_model: bool = False,
    noise_var: float | None = None,
) -> BatchedPolicy:
    """The batched policy of ``method`` for a :class:`~tldr_gym.envs.vector.TrackingVectorEnv`.

    Built as :func:`~tldr_gym.policies.methods.make_policy` builds the per-episode one (same
    arguments, same checks), then batched: oracle, nominal, pd, regressor, every task-linear
    learner (TLDR) and the gradient learners (MAML, ANIL, CoDA) as one
    :class:`BatchedControllerPolicy`; SAC and PPO as one
    :class:`~tldr_gym.policies.batched_learned.BatchedHistoryRLPolicy`; any other method (random, a
    user's own) as :class:`PerEpisodePolicies`. ``seed``: one seed for every episode's policy, or
    one per sub-env (what the episodes' policies get run one at a time).
    """
    from tldr_gym.policies.batched import BatchedControllerPolicy, BatchedTrackingController, PerEpisodePolicies
    from tldr_gym.policies.batched_learned import batched_learned_policy

    base = getattr(vector_env, "unwrapped", vector_env)
    envs = getattr(base, "envs", None)
    if not envs:
        raise ValueError(f"vector_env must be a TrackingVectorEnv, got {type(vector_env).__name__}")
    n = len(envs)
    seeds = [int(seed)] * n if isinstance(seed, (int, np.integer)) else [int(s) for s in seed]
    if len(seeds) != n:
        raise ValueError(f"seed must be one seed or one per sub-env ({n}), got {len(seeds)}")

    def build(i: int) -> Policy:
        return make_policy(
            method,
            envs[0],
            shots,
            checkpoints,
            bandwidth=bandwidth,
            forgetting=forgetting,
            checkpoint=checkpoint,
            seed=seeds[i],
            score_model=score_model,
            noise_var=noise_var,
        )

    first = build(0)
    learned = batched_learned_policy(first, n)
    if learned is not None:
        return learned
    if isinstance(first, ControllerPolicy):
        try:
            controller = BatchedTrackingController.from_controller(first.controller, n)
        except ValueError:
            pass
        else:
            return BatchedControllerPolicy(controller, first.score_from)
    return PerEpisodePolicies([first] + [build(i) for i in range(1, n)])
