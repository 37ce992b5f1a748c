"""The one interface every meta-learner shares, so benchmarks loop over methods blindly.

A :class:`MetaLearner` is meta-trained on a list of :class:`TaskData`, then
:meth:`MetaLearner.adapt` turns a support set (the shots) into a :class:`Predictor`;
:meth:`MetaLearner.prior` is the predictor before any adaptation (TLDR: the mean training
weights; MAML/ANIL: the meta-initialisation; CoDA: the mean context). Every array crossing this
interface is NumPy float64: ``x`` of shape ``(N, input_dim)``, ``y`` of shape ``(N, m)``.

The base class owns what every learner does alike: the checks of tasks and support sets, the
input standardisation and output scale fitted once per training set, and checkpoints. A learner
fills in the steps: :meth:`~MetaLearner._meta_train`, :meth:`~MetaLearner._adapt`,
:meth:`~MetaLearner.prior`, :meth:`~MetaLearner._checkpoint_tensors` and
:meth:`~MetaLearner._restore`. :class:`TaskLinearLearner` declares the learners whose tasks
differ only by a weight vector, ``y = V(x) w``, which the controllers adapt online themselves.
"""

from __future__ import annotations

import dataclasses
import inspect
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch

from tldr_gym.meta.checkpoints import (
    checkpoint_files,
    read_header,
    read_tensors,
    tensor_file_shapes,
    write_checkpoint,
)
from tldr_gym.meta.interface import Predictor, TaskData
from tldr_gym.meta.nets import input_statistics, torch_dtype
from tldr_gym.meta.validation import (
    check_positive_int,
    check_tasks,
    check_xy,
    config_from_dict,
    config_to_dict,
    pad_tasks,
    stack_xy,
)

if TYPE_CHECKING:
    from tldr_gym.meta.predictors import LinearPredictor


def _options(fn: Callable, given: Mapping[str, Any], what: str) -> None:
    """Refuse keyword options that ``fn`` does not declare (keyword-only parameters)."""
    valid = [n for n, p in inspect.signature(fn).parameters.items() if p.kind is inspect.Parameter.KEYWORD_ONLY]
    unknown = sorted(set(given) - set(valid))
    if unknown:
        raise ValueError(f"{what} got unknown option(s) {unknown}; valid options are {valid}")


class MetaLearner(ABC):
    """Meta-train on tasks, adapt on a support set, predict.

    Parameters
    ----------
    input_dim, n_outputs
        ``d`` and ``m``: inputs (N, d), targets (N, m).
    config
        The learner's config dataclass; a field ``dtype`` ("float32" or "float64") sets the
        torch dtype of training (float64 without one).
    """

    name: ClassVar[str]
    """the registry name, also written into checkpoints"""

    def __init__(self, input_dim: int, n_outputs: int, config: Any):
        self.config = config
        self.input_dim = check_positive_int("input_dim", input_dim)
        self.n_outputs = check_positive_int("n_outputs", n_outputs)
        names = {f.name for f in dataclasses.fields(config)} if dataclasses.is_dataclass(config) else set()
        self._dtype = torch_dtype(config.dtype) if "dtype" in names else torch.float64
        self.input_mean = torch.zeros(self.input_dim, dtype=self._dtype)
        """input standardisation: the training inputs' column means (d,)"""
        self.input_std = torch.ones(self.input_dim, dtype=self._dtype)
        """input standardisation: the training inputs' column standard deviations (d,), floored"""
        self.output_scale = 1.0
        """the training targets' root mean square: networks fit ``y / output_scale``"""
        self.history: list[dict[str, float]] = []
        """training curve: one dict of numbers (step, loss) per logged step"""

    @property
    def rank(self) -> int | None:
        """The learner's rank (TLDR's r, CoDA's context dimension); None for a method without one."""
        return None

    # -- training ----------------------------------------------------------------------------------
    def meta_train(self, tasks: Sequence[TaskData], progress: bool = False, **options: Any) -> MetaLearner:
        """Fit the shared parameters on the training tasks; returns ``self``.

        Checks the tasks, fits the input standardisation and the output scale on all of them,
        pads them to one size and runs the learner's :meth:`_meta_train`; ``options`` are its
        keyword-only parameters (unknown names raise ``ValueError``).
        """
        _options(self._meta_train, options, f"{self.name}.meta_train")
        tasks = check_tasks(tasks, self.input_dim, self.n_outputs)
        x_all, y_all = stack_xy(tasks)
        mean, std = input_statistics(x_all)
        self.input_mean = torch.from_numpy(mean).to(self._dtype)
        self.input_std = torch.from_numpy(std).to(self._dtype)
        self.output_scale = float(np.sqrt(np.mean(y_all**2))) or 1.0
        X, Y, M = pad_tasks(tasks)
        self.history = []
        self._meta_train(tasks, X, Y, M, progress, **options)
        return self

    @abstractmethod
    def _meta_train(
        self, tasks: list[TaskData], X: torch.Tensor, Y: torch.Tensor, M: torch.Tensor, progress: bool
    ) -> None:
        """Train on checked ``tasks``, padded as float64 ``X`` (T, N, d), ``Y`` (T, N, m) (not
        scaled) and mask ``M`` (T, N); ``input_mean``, ``input_std`` and ``output_scale`` are set."""

    # -- adaptation --------------------------------------------------------------------------------
    def adapt(self, x: np.ndarray, y: np.ndarray, **options: Any) -> Predictor:
        """The predictor adapted to one task from its support set ``x`` (N, d), ``y`` (N, m).

        An empty support set gives the prior (with a ``RuntimeWarning``); ``options`` are the
        learner's :meth:`_adapt` keyword-only parameters (MAML, ANIL, CoDA: ``steps``).
        """
        _options(self._adapt, options, f"{self.name}.adapt")
        x, y = check_xy(x, y, self.input_dim, self.n_outputs, what="support set")
        if x.shape[0] == 0:
            warnings.warn("empty support set: returning the prior", RuntimeWarning, stacklevel=2)
            return self.prior()
        return self._adapt(x, y, **options)

    @abstractmethod
    def _adapt(self, x: np.ndarray, y: np.ndarray) -> Predictor:
        """Adapt to a checked, non-empty support set ``x`` (N, d), ``y`` (N, m) float64."""

    @abstractmethod
    def prior(self) -> Predictor:
        """The predictor before any adaptation."""

    # -- checkpoints -------------------------------------------------------------------------------
    def save(self, directory: str | Path, metadata: Mapping[str, Any] | None = None) -> Path:
        """Write a checkpoint (safetensors + JSON) into ``directory``; returns its path.

        ``metadata`` (JSON data) is stored as given: the evaluation code records ``env_id`` or
        ``system``, ``rows`` and the training-data spec, which :func:`tldr_gym.meta.load` checks.
        """
        header = {
            "method": self.name,
            "input_dim": self.input_dim,
            "n_outputs": self.n_outputs,
            "rank": self.rank,
            "config": config_to_dict(self.config),
            "output_scale": self.output_scale,
            "history": self.history,
            "metadata": dict(metadata or {}),
        }
        extra = self._checkpoint_header()
        clash = sorted(
            set(extra) & (set(header) | {"format", "tensors", "tensors_sha256", "field_sha256", "header_sha256"})
        )
        if clash:
            raise ValueError(f"{type(self).__name__}._checkpoint_header may not set the shared field(s) {clash}")
        tensors = {"input_mean": self.input_mean, "input_std": self.input_std, **self._checkpoint_tensors()}
        return write_checkpoint(directory, {**header, **extra}, tensors)

    @abstractmethod
    def _checkpoint_tensors(self) -> dict[str, torch.Tensor]:
        """The learner's own tensors (``input_mean`` and ``input_std`` are saved by the base)."""

    def _checkpoint_header(self) -> dict[str, Any]:
        """The learner's own JSON header fields (none by default)."""
        return {}

    @classmethod
    def _check_header(cls, header: dict[str, Any], where: Any) -> None:
        """Validate the learner's own header fields (raise ``ValueError`` naming the field and
        ``where``); runs before any tensor is read. Nothing by default."""

    @classmethod
    def load(cls, directory: str | Path) -> MetaLearner:
        """Read a checkpoint written by this learner's :meth:`save`.

        The header is validated before any tensor is read (method, dimensions, rank, config,
        output scale, history), then the tensor file against its checksum and shape table.
        """
        from tldr_gym.meta.registry import get_learner

        where = checkpoint_files(directory)[0]
        header = read_header(directory)
        if header["method"] != cls.name:
            raise ValueError(f"checkpoint {where} holds method {header['method']!r}, asked for {cls.name!r}")
        spec = get_learner(cls.name)
        config = config_from_dict(spec.config_cls, header["config"])
        shapes = tensor_file_shapes(directory, header)
        implied = cls._expected_tensors(header["input_dim"], header["n_outputs"], config, header, shapes)
        for k, shape in implied.items():
            if shapes.get(k) != tuple(shape):
                sized = ", ".join(
                    f"{f} = {v}" for f, v in header["config"].items() if isinstance(v, list) or f == spec.rank_field
                )
                raise ValueError(
                    f"checkpoint {where}: tensor {k!r} has shape {shapes.get(k)} in the tensor file, field "
                    f"'config' ({sized}) implies {tuple(shape)}: refused before allocating it"
                )
        tensors = read_tensors(directory, header)
        learner = cls(header["input_dim"], header["n_outputs"], config)
        for k in ("input_mean", "input_std"):
            if k not in tensors or tuple(tensors[k].shape) != (learner.input_dim,):
                raise ValueError(f"checkpoint {where}: tensor {k!r} must have shape ({learner.input_dim},)")
        if not torch.all(tensors["input_std"] > 0):
            raise ValueError(f"checkpoint {where}: tensor 'input_std' must be positive")
        learner.input_mean = tensors["input_mean"].to(learner._dtype)
        learner.input_std = tensors["input_std"].to(learner._dtype)
        learner.output_scale = float(header["output_scale"])
        learner.history = [dict(h) for h in header["history"]]
        learner._restore(header, tensors, str(where))
        return learner

    @classmethod
    def _expected_tensors(
        cls, input_dim: int, n_outputs: int, config: Any, header: dict[str, Any], shapes: Mapping[str, tuple[int, ...]]
    ) -> dict[str, tuple[int, ...]]:
        """The learner's own tensors and the shapes ``config`` implies (``shapes``: those the tensor
        file holds, for a size the config leaves open), computed without building the learner:
        :meth:`load` compares them with the tensor file's header before anything of the config's
        size is allocated. None by default."""
        return {}

    @abstractmethod
    def _restore(self, header: dict[str, Any], tensors: dict[str, torch.Tensor], where: str) -> None:
        """Load the learner's own state from a validated header and the tensors (check their
        shapes against the config with :func:`tldr_gym.meta.checkpoints.expect_shapes`)."""


class TaskLinearLearner(MetaLearner):
    """A learner of ``y = V(x) w (+ b(x))``: tasks differ only by the weights ``w`` (r,).

    Its features are plain NumPy functions, so a controller can run least squares or RLS on
    them online instead of calling :meth:`adapt`.
    """

    @property
    @abstractmethod
    def rank(self) -> int:
        """``r``, the number of task weights."""

    @property
    @abstractmethod
    def noise_var(self) -> float:
        """The observation noise variance assumed by adaptation (units of ``y`` squared)."""

    @abstractmethod
    def features(self, x: np.ndarray) -> np.ndarray:
        """``V(x)``: (N, m, r) for ``x`` (N, d), or (m, r) for one point (d,)."""

    @property
    def bias_feature(self) -> Callable[[np.ndarray], np.ndarray] | None:
        """The task-independent term ``b``: (N, d) -> (N, m), or None when the model has none."""
        return None

    def columns(self, x: np.ndarray) -> np.ndarray:
        """``V(x)`` with ``b(x)`` as one more column when the model has a bias: (N, m, r (+ 1)) for
        finite inputs ``x`` (N, d), or (m, r (+ 1)) for one point (d,), in one call.

        What an online model evaluates once per transition for both the features and the bias.
        This default calls :meth:`features` and :attr:`bias_feature`; a learner whose network
        computes both in one pass overrides it (TLDR, without re-checking ``x``)."""
        v = self.features(x)
        bias = self.bias_feature
        return v if bias is None else np.concatenate([v, np.asarray(bias(x))[..., None]], axis=-1)

    @abstractmethod
    def prior(self) -> LinearPredictor:
        """The weights' prior as a predictor."""

    def adapt(self, x: np.ndarray, y: np.ndarray, **options: Any) -> LinearPredictor:
        """The weights' posterior given the support set, as a predictor."""
        return super().adapt(x, y, **options)  # type: ignore[return-value]
