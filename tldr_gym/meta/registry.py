"""The learner registry: one :class:`LearnerSpec` per method name, and everything that reads it.

Each learner registers itself at the bottom of its own module (``register_learner(LearnerSpec(...))``);
:func:`make_learner`, :func:`tldr_gym.meta.checkpoints.load`, :func:`learner_names`, :func:`learner_preset` and
:func:`learners_for` (the methods that apply to a system or env: those with a preset) know a
method only through its spec, so a learner defined anywhere (a test file, a plug-in) works with
them once registered.

This module imports neither torch nor the learners: the built-in learners' names are listed in
:data:`BUILTIN_LEARNERS` with the module that registers each, and their modules (torch with them)
are imported the first time a spec is asked for. :func:`learner_names` alone (what the CLI's
``--help`` needs) imports nothing.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from tldr_gym.meta.base import MetaLearner

_NAME = re.compile(r"^[a-z][a-z0-9_\-]*$")

#: the built-in learners, in the registry's order: name -> the module whose import registers it
BUILTIN_LEARNERS: Mapping[str, str] = {
    "tldr": "tldr_gym.meta.tldr",
    "tldr-rb": "tldr_gym.meta.tldr",
    "maml": "tldr_gym.meta.maml",
    "anil": "tldr_gym.meta.maml",
    "coda": "tldr_gym.meta.coda",
}


@dataclass(frozen=True)
class LearnerSpec:
    """Everything a method name stands for."""

    name: str
    """the method name (lower case), also the learner class's ``name``"""
    config_cls: type
    """the config dataclass"""
    learner_cls: type[MetaLearner]
    """the :class:`~tldr_gym.meta.base.MetaLearner` subclass, built as ``learner_cls(input_dim, n_outputs, config)``"""
    rank_field: str | None = None
    """the config field that :func:`make_learner`'s ``rank`` sets (None: the method has no rank)"""
    config_defaults: Mapping[str, Any] = field(default_factory=dict)
    """config fields this name forces (ANIL: ``head_only=True``)"""
    presets: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    """per target (a system name or an env id): ``{"rank": int | None, "config": {...}}``"""
    description: str = ""
    """one line for listings"""


_REGISTRY: dict[str, LearnerSpec] = {}
_builtins_loaded = False


def _load_builtins() -> None:
    """Import the built-in learners' modules (they register themselves), once; the registry then
    lists the built-ins first, in :data:`BUILTIN_LEARNERS`'s order."""
    global _builtins_loaded
    if _builtins_loaded:
        return
    for module in dict.fromkeys(BUILTIN_LEARNERS.values()):
        importlib.import_module(module)
    missing = [n for n in BUILTIN_LEARNERS if n not in _REGISTRY]
    if missing:
        raise RuntimeError(f"built-in learner(s) {missing} did not register on import")
    order = [*BUILTIN_LEARNERS, *(n for n in _REGISTRY if n not in BUILTIN_LEARNERS)]
    specs = dict(_REGISTRY)
    _REGISTRY.clear()
    _REGISTRY.update((n, specs[n]) for n in order)
    _builtins_loaded = True


def _config_values(spec: LearnerSpec, rank: Any, config: Mapping[str, Any]) -> dict[str, Any]:
    """The config fields of a learner of ``spec`` with ``rank`` and ``config`` given."""
    values = dict(config)
    for k, v in spec.config_defaults.items():
        if k in values and values[k] != v:
            raise ValueError(f"method {spec.name!r} forces {k} = {v!r}, got {values[k]!r}")
        values[k] = v
    if spec.rank_field is not None and rank is not None:
        if spec.rank_field in values and values[spec.rank_field] != rank:
            raise ValueError(f"rank = {rank!r} and {spec.rank_field} = {values[spec.rank_field]!r} disagree; give one")
        values[spec.rank_field] = rank
    return values


def register_learner(spec: LearnerSpec) -> LearnerSpec:
    """Add ``spec`` to the registry; raises ``ValueError`` for a taken name or an inconsistent spec
    (every preset is built into a config, so a bad preset fails here, not at training)."""
    from tldr_gym.meta.validation import config_from_dict, is_int

    # A MetaLearner subclass exists only once tldr_gym.meta.base is imported: look it up there
    # rather than import it (the learners' base class loads checkpoints through this registry).
    base = sys.modules.get("tldr_gym.meta.base")

    if not isinstance(spec, LearnerSpec):
        raise ValueError(f"register_learner needs a LearnerSpec, got {type(spec).__name__}")
    if not (isinstance(spec.name, str) and _NAME.match(spec.name)):
        raise ValueError(f"learner name {spec.name!r} is invalid; expected lower case letters, digits, '_' or '-'")
    builtin = BUILTIN_LEARNERS.get(spec.name)
    own_module = getattr(spec.learner_cls, "__module__", "")
    if spec.name in _REGISTRY or (
        builtin is not None and not (own_module == builtin or own_module.startswith(builtin + "."))
    ):
        raise ValueError(
            f"a learner named {spec.name!r} is already registered; registered: {', '.join(learner_names())}"
        )
    if not dataclasses.is_dataclass(spec.config_cls) or not isinstance(spec.config_cls, type):
        raise ValueError(f"learner {spec.name!r}: config_cls must be a dataclass type, got {spec.config_cls!r}")
    if not (isinstance(spec.learner_cls, type) and base is not None and issubclass(spec.learner_cls, base.MetaLearner)):
        raise ValueError(f"learner {spec.name!r}: learner_cls must subclass MetaLearner, got {spec.learner_cls!r}")
    if getattr(spec.learner_cls, "name", None) != spec.name:
        raise ValueError(
            f"learner {spec.name!r}: {spec.learner_cls.__name__}.name is "
            f"{getattr(spec.learner_cls, 'name', None)!r}, not {spec.name!r}"
        )
    fields = [f.name for f in dataclasses.fields(spec.config_cls)]
    if spec.rank_field is not None and spec.rank_field not in fields:
        raise ValueError(
            f"learner {spec.name!r}: rank_field {spec.rank_field!r} is not a field of "
            f"{spec.config_cls.__name__}; valid fields are {fields}"
        )
    bad = sorted(set(spec.config_defaults) - set(fields))
    if bad:
        raise ValueError(
            f"learner {spec.name!r}: config_defaults names unknown field(s) {bad}; valid fields are {fields}"
        )
    for target, preset in spec.presets.items():
        where = f"learner {spec.name!r} preset {target!r}"
        if not (isinstance(preset, Mapping) and set(preset) == {"rank", "config"}):
            raise ValueError(f"{where} must be a mapping with exactly the keys 'rank' and 'config'")
        rank = preset["rank"]
        if spec.rank_field is None and rank is not None:
            raise ValueError(f"{where}: rank = {rank!r}, but the method has no rank (use None)")
        if spec.rank_field is not None and not (rank == "auto" or (is_int(rank) and rank >= 1)):
            raise ValueError(f"{where}: rank = {rank!r} is invalid; valid range is integers >= 1")
        try:
            config_from_dict(spec.config_cls, _config_values(spec, rank, preset["config"]))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where} is invalid: {exc}") from None
    frozen = dataclasses.replace(
        spec,
        config_defaults=dict(spec.config_defaults),
        presets={k: copy.deepcopy(dict(v)) for k, v in spec.presets.items()},
    )
    _REGISTRY[spec.name] = frozen
    return frozen


def unregister_learner(name: str) -> None:
    """Remove a registered learner (for tests and plug-ins that clean up after themselves)."""
    get_learner(name)
    del _REGISTRY[name]


def learner_names() -> tuple[str, ...]:
    """The registered method names: the built-ins, then the others in registration order (imports
    no learner)."""
    if not _builtins_loaded:
        return tuple(dict.fromkeys([*BUILTIN_LEARNERS, *_REGISTRY]))
    return tuple(_REGISTRY)


def get_learner(name: str) -> LearnerSpec:
    """The spec of ``name``; ``ValueError`` listing the valid names otherwise."""
    _load_builtins()
    if not isinstance(name, str) or name not in _REGISTRY:
        raise ValueError(f"unknown method {name!r}; valid methods are {', '.join(_REGISTRY)}")
    return _REGISTRY[name]


def check_method(name: str) -> str:
    """``name`` if it is registered; ``ValueError`` listing the valid names otherwise."""
    return get_learner(name).name


def config_class(name: str) -> type:
    """The config dataclass of method ``name``."""
    return get_learner(name).config_cls


def learner_preset(method: str, target: str) -> tuple[int | str | None, dict[str, Any]]:
    """The rank and config fields ``method`` uses on ``target`` (a system name or an env id).

    Raises ``ValueError`` naming the valid targets. The result is a copy: change it freely.
    """
    spec = get_learner(method)
    if target not in spec.presets:
        valid = ", ".join(spec.presets) or "none"
        applying = ", ".join(learners_for(target)) or "none"
        raise ValueError(
            f"method {method!r} has no preset for {target!r}; valid targets are {valid}; "
            f"the methods with a preset for {target!r} are {applying}"
        )
    preset = spec.presets[target]
    return preset["rank"], copy.deepcopy(dict(preset["config"]))


def learners_for(target: str) -> tuple[str, ...]:
    """The methods that apply to ``target`` (a system name or an env id): those with a preset for
    it, in registration order (tldr-rb, the rigid-body-structured TLDR, has presets for the
    joint chains only, not for the dipole)."""
    _load_builtins()  # presets are the specs' own: the built-ins must be registered to be read
    return tuple(name for name, spec in _REGISTRY.items() if target in spec.presets)


def check_applies(method: str, target: str) -> str:
    """``method`` if it is registered and has a preset for ``target``; ``ValueError`` naming the
    method, the target and the methods that apply to it otherwise."""
    spec = get_learner(method)
    if target not in spec.presets:
        applying = ", ".join(learners_for(target)) or "none"
        raise ValueError(
            f"method {method!r} does not apply to {target!r} (it has no preset for it); "
            f"the methods that apply to {target!r} are {applying}"
        )
    return spec.name


def make_learner(method: str, input_dim: int, n_outputs: int, rank: int | str | None, **config: Any) -> MetaLearner:
    """A fresh learner for ``x`` in R^input_dim and ``y`` in R^n_outputs.

    ``rank`` sets the method's rank field (TLDR's r or ``"auto"``, CoDA's context dimension);
    a method without one (MAML, ANIL) ignores it. ``config`` holds fields of the method's config
    dataclass (unknown names or values of the wrong kind raise ``ValueError``).
    """
    from tldr_gym.meta.validation import config_from_dict

    spec = get_learner(method)
    values = _config_values(spec, rank, config)
    return spec.learner_cls(input_dim, n_outputs, config_from_dict(spec.config_cls, values))


def __getattr__(name: str) -> Any:  # names that moved out in 0.2, deprecated
    from tldr_gym._moved import moved_name

    return moved_name("tldr_gym.meta.registry", name)
