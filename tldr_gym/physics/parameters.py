"""Physical parameters as data: a frozen dataclass per system and a distribution over it.

Every distribution has three named splits:

``train``
    the ranges meta-training draws from;
``test``
    the same ranges, drawn afresh (other seeds, other tasks);
``ood``
    out of distribution: every parameter is drawn from the bands just outside its training
    range, so every ``ood`` draw lies outside the training box.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, Self, TypeVar

import numpy as np

SPLITS = ("train", "test", "ood")


def check_split(split: str) -> str:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid splits are {', '.join(SPLITS)}")
    return split


@dataclass(frozen=True)
class ParamRange:
    """The training range ``[low, high]`` of one parameter and its out-of-distribution bands
    ``[ood_low, low)`` and ``(high, ood_high]``."""

    low: float
    high: float
    ood_low: float
    ood_high: float
    unit: str = ""
    description: str = ""

    def __post_init__(self) -> None:
        if not (self.ood_low <= self.low <= self.high <= self.ood_high):
            raise ValueError(f"need ood_low <= low <= high <= ood_high, got {self}")

    def sample(self, rng: np.random.Generator, split: str) -> float:
        if split != "ood":
            return float(rng.uniform(self.low, self.high))
        below, above = self.low - self.ood_low, self.ood_high - self.high
        u = rng.uniform(0.0, below + above)
        return float(self.ood_low + u if u < below else self.high + (u - below))

    def describe(self, split: str) -> str:
        if split == "ood":
            return f"[{self.ood_low:g}, {self.low:g}) U ({self.high:g}, {self.ood_high:g}]"
        return f"[{self.low:g}, {self.high:g}]"


_FLOAT_MAX = float(np.finfo(np.float64).max)


def _monomial(term: tuple[str, ...]) -> str:
    counts = {n: term.count(n) for n in dict.fromkeys(term)}
    return " ".join(n if k == 1 else f"{n}^{k}" for n, k in counts.items())


class PhysicalParams:
    """Mixin for the frozen parameter dataclasses: validation, vectors and dicts.

    Subclasses list their strictly positive and their non-negative fields, the quantities
    derived from them (``_derived``: a label and its terms, each term a product of fields, a field
    repeated for a power), and add cross-field rules in ``_check_consistency``.

    Every field must be a finite real number, and so must every derived quantity: a value such
    as ``length1 = 1e300`` is finite but its square is not, so it is refused as out of range.
    There is no other upper bound: a finite but extreme value (``damping = 1e12``) is accepted,
    and a simulation that cannot follow it ends its episode as diverged.
    """

    _positive: ClassVar[tuple[str, ...]] = ()
    _nonnegative: ClassVar[tuple[str, ...]] = ()
    _derived: ClassVar[tuple[tuple[str, tuple[tuple[str, ...], ...]], ...]] = ()

    def __post_init__(self) -> None:
        for name in self.names():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise ValueError(f"parameter {name!r} must be a real number, got {value!r}")
            value = float(value)
            object.__setattr__(self, name, value)
            if name in self._positive and not (np.isfinite(value) and value > 0):
                raise ValueError(f"parameter {name!r} = {value!r} is invalid; valid range is (0, inf)")
            if name in self._nonnegative and not (np.isfinite(value) and value >= 0):
                raise ValueError(f"parameter {name!r} = {value!r} is invalid; valid range is [0, inf)")
            if not np.isfinite(value):
                raise ValueError(f"parameter {name!r} = {value!r} is invalid; it must be finite")
        self._check_derived()
        self._check_consistency()

    def _check_derived(self) -> None:
        for label, terms in self._derived:
            values = [math.prod(getattr(self, n) for n in term) for term in terms]
            if all(map(math.isfinite, values)) and math.isfinite(sum(values)):
                continue
            bad = [term for term, v in zip(terms, values) if not math.isfinite(v)] or list(terms)
            # only factors above 1 make a product overflow: those are the ones to name
            names = list(dict.fromkeys(n for term in bad for n in term if getattr(self, n) > 1))
            names = names or list(dict.fromkeys(n for term in bad for n in term))
            formula = " + ".join(_monomial(term) for term in terms)
            given = ", ".join(f"{n!r} = {getattr(self, n)!r}" for n in names)
            raise ValueError(
                f"parameter(s) {given} out of range: {label} = {formula} overflows; every "
                f"quantity derived from the parameters must be finite (below {_FLOAT_MAX:.3g})"
            )

    def _check_consistency(self) -> None:
        pass

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))  # type: ignore[arg-type]

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)  # type: ignore[call-overload]

    def as_vector(self) -> np.ndarray:
        return np.array([getattr(self, n) for n in self.names()], dtype=np.float64)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], base: Self | None = None) -> Self:
        """Build from a mapping of field name -> real number; fields missing from it come from
        ``base``."""
        if not isinstance(values, Mapping):
            raise ValueError(
                f"parameters must be a mapping of parameter name -> real number, got {values!r} "
                f"({type(values).__name__}); valid names are {list(cls.names())}"
            )
        unknown = sorted(set(values) - set(cls.names()), key=repr)
        if unknown:
            raise ValueError(
                f"unknown parameter name(s) {unknown} for {cls.__name__}; valid names are {list(cls.names())}"
            )
        if base is None:
            missing = sorted(set(cls.names()) - set(values))
            if missing:
                raise ValueError(f"missing parameter(s) {missing} for {cls.__name__}")
            return cls(**values)
        return dataclasses.replace(base, **values)  # type: ignore[type-var]


P = TypeVar("P", bound=PhysicalParams)


class ParamDistribution(Generic[P]):
    """Independent uniform draws of every field of ``params_cls`` from its :class:`ParamRange`."""

    def __init__(self, params_cls: type[P], ranges: Mapping[str, ParamRange]):
        names = params_cls.names()
        if set(ranges) != set(names):
            raise ValueError(f"ranges must cover exactly {names}, got {sorted(ranges)}")
        self.params_cls = params_cls
        self.ranges = {n: ranges[n] for n in names}

    def sample(self, rng: np.random.Generator, split: str = "train") -> P:
        check_split(split)
        return self.params_cls(**{n: r.sample(rng, split) for n, r in self.ranges.items()})

    def mean(self) -> P:
        """The centre of the training box: the nominal model."""
        return self.params_cls(**{n: 0.5 * (r.low + r.high) for n, r in self.ranges.items()})

    def table(self) -> str:
        """A Markdown table of every parameter's range per split."""
        rows = [
            "| parameter | unit | description | train / test | ood |",
            "|---|---|---|---|---|",
        ]
        for name, r in self.ranges.items():
            rows.append(f"| `{name}` | {r.unit} | {r.description} | {r.describe('train')} | {r.describe('ood')} |")
        return "\n".join(rows)
