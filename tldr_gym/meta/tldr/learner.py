"""The TLDR learner: its feature network, trainer and Bayesian adapter put together."""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from tldr_gym.meta.base import TaskData, TaskLinearLearner
from tldr_gym.meta.checkpoints import expect_shapes, header_numbers, header_positive
from tldr_gym.meta.nets import layer_sizes
from tldr_gym.meta.predictors import LinearPredictor
from tldr_gym.meta.registry import LearnerSpec, register_learner
from tldr_gym.meta.tasks import experiment_system
from tldr_gym.meta.tldr.adapter import posterior, prior_moments
from tldr_gym.meta.tldr.config import TLDRConfig
from tldr_gym.meta.tldr.network import FeatureNetwork
from tldr_gym.meta.tldr.trainers import Trainer
from tldr_gym.meta.validation import as_batch


class TLDR(TaskLinearLearner):
    """The task-linear deep representation ``y = V(x; theta) w`` (``V`` in R^{m x r}).

    Meta-training fits ``theta`` and one weight vector per training task (see
    :mod:`tldr_gym.meta.tldr.trainers`); adaptation is closed-form Bayesian linear regression on
    the learned features, with a Gaussian prior fitted to the training weights and the noise
    variance estimated from the training residuals (see :mod:`tldr_gym.meta.tldr.adapter`).
    """

    name = "tldr"

    def __init__(self, input_dim: int, n_outputs: int, config: TLDRConfig | None = None):
        config = config if config is not None else TLDRConfig()
        if config.structure == "rigid_body":
            config = rigid_body_config(config, input_dim)
        super().__init__(input_dim, n_outputs, config)
        layer_sizes(self.input_dim, self.config.hidden, self.n_outputs)
        if self.config.acceleration_inputs >= self.input_dim:
            raise ValueError(
                f"acceleration_inputs = {self.config.acceleration_inputs} is invalid for {self.input_dim} "
                f"inputs; valid range is [0, {self.input_dim - 1}]"
            )
        free = self.input_dim - 1 - self.config.acceleration_inputs
        if self.config.velocity_inputs > free:
            raise ValueError(
                f"velocity_inputs = {self.config.velocity_inputs} is invalid for {self.input_dim} inputs with "
                f"acceleration_inputs = {self.config.acceleration_inputs}; valid range is [0, {free}]"
            )
        self.joints: int | None = self.input_dim // 4 if self.config.structure == "rigid_body" else None
        """the chain's joint count n of a rigid-body-structured model (inputs 4n wide); None otherwise"""
        self.net = FeatureNetwork(self.input_dim, self.n_outputs, self.config, self._dtype)
        self.net.set_normalisation(self.input_mean, self.input_std, self.output_scale)
        self.net.reset(self.net.rank)
        self.train_weights = np.zeros((0, self.rank))
        """the training tasks' weights (T, r), one row per task in training order"""
        self._noise_var = 1.0
        self.singular_values: np.ndarray = np.zeros(0)
        """singular values of the training weights (with rank="auto": of the whitened ones it truncated)"""

    @property
    def rank(self) -> int:
        return self.net.rank

    @property
    def noise_var(self) -> float:
        return self._noise_var

    @property
    def params(self) -> dict[str, torch.Tensor]:
        """The feature network's parameters."""
        return self.net.params

    # -- features --------------------------------------------------------------------------------
    def check_joints(self, width: int, what: str = "inputs") -> None:
        """Refuse inputs ``width`` columns wide when the model is rigid-body structured for another
        joint count (an n-joint model reads ``(sin q, cos q, q', q'')``, 4n columns)."""
        if self.joints is not None and width != self.input_dim:
            other = f" ({width // 4} joint(s))" if width % 4 == 0 else ""
            raise ValueError(
                f"{self.name} model built for {self.joints} joint(s) (inputs (sin q, cos q, q', q'') of "
                f"{self.input_dim} columns) got {what} of {width} columns{other}: use a model trained "
                f"for that env"
            )

    def _features_np(self, x: np.ndarray) -> np.ndarray:
        return self._checked_columns(x)[..., : self.rank]

    def _bias_np(self, x: np.ndarray) -> np.ndarray:
        return self._checked_columns(x)[..., self.rank]

    def _checked_columns(self, x: np.ndarray) -> np.ndarray:
        """The columns at checked finite inputs ``x``; with structured inputs (polynomial in the
        velocities and accelerations: a rigid-body model's Coriolis terms are quadratic) huge
        finite inputs can overflow them, which is refused rather than returned as NaN or inf."""
        cols = self.net.numpy_columns(x)
        if self.net.structured_inputs and not np.isfinite(cols).all():
            d = self.net.net_inputs
            big = float(np.abs(x[..., d:]).max())
            raise ValueError(
                f"{self.name}: inputs x with velocities/accelerations up to {big:.3g} overflow the model's "
                f"features (polynomial in them, the velocities squared); valid range: inputs whose features "
                f"are finite, |q'| and |q''| well below 1e150"
            )
        return cols

    def features(self, x: np.ndarray) -> np.ndarray:
        """The learned features ``V(x)``, (N, m, r) for x (N, d) or (m, r) for one point; NumPy only."""
        if np.ndim(x) >= 1:
            self.check_joints(np.shape(x)[-1])
        xb, single = as_batch(x, self.input_dim)
        v = self._features_np(xb)
        return v[0] if single else v

    @property
    def bias_feature(self) -> Callable[[np.ndarray], np.ndarray] | None:
        """The shared feature ``v0``: (N, d) -> (N, m) (or (d,) -> (m,)) of the task-affine
        model; None without ``affine``."""
        return self._bias_checked if self.config.affine else None

    def _bias_checked(self, x: np.ndarray) -> np.ndarray:
        xb, single = as_batch(x, self.input_dim)
        b = self._bias_np(xb)
        return b[0] if single else b

    def columns(self, x: np.ndarray) -> np.ndarray:
        """``V(x)`` and, with ``affine``, the bias ``v0(x)`` as its last column, (N, m, r (+ 1)) for
        x (N, d) or (m, r (+ 1)) for one point (d,): one forward pass of the network for both.
        ``x`` must be finite float64 of the right width; it is not re-checked (the control loop
        checks its inputs once), except for its width on a rigid-body-structured model."""
        if self.joints is not None and x.shape[-1] != self.input_dim:
            self.check_joints(x.shape[-1])
        return self.net.numpy_columns(x)

    def features_torch(self, x: torch.Tensor) -> torch.Tensor:
        """``V(x)`` as a differentiable torch tensor (..., m, r)."""
        return self.net.torch_columns(x)[..., : self.rank]

    # -- meta-training ---------------------------------------------------------------------------
    def meta_train(self, tasks: Sequence[TaskData], progress: bool = False, **options: Any) -> TLDR:
        """See :meth:`MetaLearner.meta_train`; a rigid-body-structured model first checks the
        tasks' joint count."""
        for t, task in enumerate(tasks):
            if np.ndim(task.x) == 2:
                self.check_joints(np.shape(task.x)[1], f"task {t}'s inputs")
        super().meta_train(tasks, progress, **options)
        return self

    def _meta_train(
        self,
        tasks: list[TaskData],
        X: torch.Tensor,
        Y: torch.Tensor,
        M: torch.Tensor,
        progress: bool,
        *,
        callback: Callable[[int, TLDR], None] | None = None,
        callback_every: int = 100,
    ) -> None:
        """Algorithm 1 (or DAIML), then the optional L-BFGS refinement. ``callback(step, self)``
        runs every ``callback_every`` steps and at the end (the identification curves use it);
        it does not change the trained model."""
        cfg = self.config
        X, Y, M = (a.to(self._dtype) for a in (X, Y, M))
        net = self.net
        net.set_normalisation(self.input_mean, self.input_std, self.output_scale)
        auto = cfg.rank == "auto"
        gen = net.reset(cfg.max_rank if auto else int(cfg.rank))
        W = torch.randn(len(tasks), self.rank, generator=gen, dtype=torch.float64).to(self._dtype)
        trainer = Trainer(net, cfg, X, Y, M, self.history)

        def report(step: int, W: torch.Tensor, project: bool) -> None:
            self._finish(trainer, W, project)
            assert callback is not None  # report is used only with a callback
            callback(step, self)

        rep = report if callback is not None else None
        wd = cfg.auto_weight_decay if auto else cfg.weight_decay
        trainer.head_decay = wd if auto else 0.0
        W = trainer.adam(W, cfg.steps, wd, progress, rep, callback_every, offset=0)
        trainer.head_decay = 0.0
        total = cfg.steps
        if auto:
            W, self.singular_values = net.truncate_rank(W, X, M, cfg.rank_tol)
            W = trainer.adam(W, cfg.auto_finetune_steps, cfg.weight_decay, progress, rep, callback_every, offset=total)
            total += cfg.auto_finetune_steps
        if cfg.lbfgs_steps > 0:
            if rep is not None:
                rep(total, W, False)
            W = trainer.lbfgs(W, progress, rep, total)
            total += cfg.lbfgs_steps
        if cfg.closed_form_head:
            W = trainer.fit_head(cfg.head_sweeps, total)
        self._finish(trainer, W, project=cfg.lbfgs_steps > 0 and cfg.refine == "projected")
        if callback is not None:
            callback(total, self)

    def _finish(self, trainer: Trainer, W: torch.Tensor, project: bool) -> None:
        """Record the training weights, residual noise and singular values of the current model."""
        with torch.no_grad():
            _, sq, W_used = trainer.loss(W.detach(), 0.0, project=project)
        self.train_weights = W_used.detach().to(torch.float64).numpy().copy()
        floor = 1e-12 * self.output_scale**2
        self._noise_var = float(self.config.noise_var) if self.config.noise_var is not None else max(float(sq), floor)
        if self.config.rank != "auto":  # auto keeps the whitened values its truncation used
            self.singular_values = np.linalg.svd(self.train_weights, compute_uv=False)
        self.net.invalidate()

    # -- adaptation ------------------------------------------------------------------------------
    def _predictor(self, w: np.ndarray, cov: np.ndarray) -> LinearPredictor:
        bias = self._bias_np if self.config.affine else None
        return LinearPredictor(
            self._features_np, w, bias=bias, covariance=cov, noise_var=self.noise_var, input_dim=self.input_dim
        )

    def prior(self) -> LinearPredictor:
        """The Gaussian fitted to the training weights."""
        return self._predictor(*prior_moments(self.train_weights, self.rank, self.config.prior_scale))

    def adapt(self, x: np.ndarray, y: np.ndarray, **options: Any) -> LinearPredictor:
        """See :meth:`TaskLinearLearner.adapt`; a rigid-body-structured model first checks the
        support set's joint count."""
        if np.ndim(x) == 2:
            self.check_joints(np.shape(x)[1], "a support set")
        return super().adapt(x, y, **options)

    def _adapt(self, x: np.ndarray, y: np.ndarray) -> LinearPredictor:
        """Closed-form Bayesian linear regression on the support set ``(x, y)``.

        With fewer equations (N m) than r the prior keeps the solution finite, and a warning
        says so. Targets too large for the closed form (its products overflow) raise ``ValueError``.
        """
        r = self.rank
        if x.shape[0] * self.n_outputs < r:
            warnings.warn(
                f"support set gives {x.shape[0] * self.n_outputs} equations for r = {r} weights: "
                "the solution is regularised by the prior",
                RuntimeWarning,
                stacklevel=3,
            )
        mu, cov = prior_moments(self.train_weights, r, self.config.prior_scale)
        cols = self.net.numpy_columns(x)
        V = cols[..., :r].reshape(-1, r)
        t = y.reshape(-1)
        if self.config.affine:
            t = t - cols[..., r].reshape(-1)
        with np.errstate(over="ignore", invalid="ignore"):
            w, post_cov = posterior(mu, cov, V, t, self.noise_var)
            ok = bool(np.all(np.isfinite(w)) and np.all(np.isfinite(post_cov)))
            loss = float(np.mean((V @ w - t) ** 2)) / self.output_scale**2 if ok else math.inf
        if not ok:
            raise ValueError(
                f"support targets up to {float(np.max(np.abs(y))):.3g} are out of range for this "
                f"model (output scale {self.output_scale:.3g}): the posterior is not finite"
            )
        pred = self._predictor(w, post_cov)
        pred.support_loss = loss
        return pred

    # -- checkpoints ------------------------------------------------------------------------------
    def _checkpoint_tensors(self) -> dict[str, torch.Tensor]:
        tensors = {f"net.{k}": v for k, v in self.net.params.items()}
        tensors["train_weights"] = torch.from_numpy(np.ascontiguousarray(self.train_weights))
        return tensors

    def _checkpoint_header(self) -> dict[str, Any]:
        return {"noise_var": self.noise_var, "singular_values": [float(s) for s in self.singular_values]}

    @classmethod
    def _check_header(cls, header: dict[str, Any], where: Any) -> None:
        header_positive(header, "noise_var", where)
        header_numbers(header, "singular_values", where, minimum=0.0)
        max_rank = header["config"].get("max_rank", TLDRConfig.max_rank)
        if header["config"].get("rank") == "auto" and header["rank"] > max_rank:
            raise ValueError(
                f"checkpoint {where}: field 'rank' = {header['rank']} exceeds config max_rank = {max_rank}"
            )

    @classmethod
    def _expected_tensors(
        cls, input_dim: int, n_outputs: int, config: Any, header: dict[str, Any], shapes: Mapping[str, tuple[int, ...]]
    ) -> dict[str, tuple[int, ...]]:
        rank = int(header["rank"])
        if config.structure == "rigid_body":
            config = rigid_body_config(config, input_dim)
        sizes = FeatureNetwork(input_dim, n_outputs, config, torch.float64).layer_sizes(rank)
        expected: dict[str, tuple[int, ...]] = {}
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            expected[f"net.layer{i}.weight"] = (b, a)
            expected[f"net.layer{i}.bias"] = (b,)
        T = shapes["train_weights"][0] if len(shapes.get("train_weights", ())) == 2 else 0
        expected["train_weights"] = (T, rank)
        return expected

    def _restore(self, header: dict[str, Any], tensors: dict[str, torch.Tensor], where: str) -> None:
        rank = int(header["rank"])
        self._noise_var = float(header["noise_var"])
        singular_values = header["singular_values"]
        shapes = {k: tuple(v.shape) for k, v in tensors.items()}
        expected = self._expected_tensors(self.input_dim, self.n_outputs, self.config, header, shapes)
        expect_shapes(tensors, expected, where)
        self.net.rank = rank
        self.net.params = {k[4:]: v.to(self._dtype) for k, v in tensors.items() if k.startswith("net.")}
        self.net.set_normalisation(self.input_mean, self.input_std, self.output_scale)
        self.train_weights = tensors["train_weights"].numpy().copy()
        self.singular_values = np.asarray(singular_values, dtype=np.float64)


def rigid_body_config(config: TLDRConfig, input_dim: int) -> TLDRConfig:
    """``config`` with ``structure="rigid_body"`` resolved for ``input_dim`` = 4n inputs
    ``(sin q, cos q, q', q'')``: n velocity and n acceleration inputs (a count of 0 means n)."""
    if not (isinstance(input_dim, (int, np.integer)) and input_dim >= 4 and input_dim % 4 == 0):
        raise ValueError(
            f"structure 'rigid_body' needs the inputs (sin q, cos q, q', q'') of n >= 1 joints, 4n columns; "
            f"got input_dim = {input_dim!r}"
        )
    n = int(input_dim) // 4
    for name in ("acceleration_inputs", "velocity_inputs"):
        value = getattr(config, name)
        if value not in (0, n):
            raise ValueError(
                f"structure 'rigid_body' with {n} joint(s) ({input_dim} inputs) needs {name} = {n} (or 0, "
                f"which means {n}), got {value}"
            )
    return dataclasses.replace(config, acceleration_inputs=n, velocity_inputs=n)


def infer_rank(weights: np.ndarray, tol: float = 1e-2) -> int:
    """The number of singular values of ``weights`` (T, r) above ``tol`` times the largest."""
    s = np.linalg.svd(np.asarray(weights, dtype=np.float64), compute_uv=False)
    if s.size == 0 or s[0] == 0 or not math.isfinite(float(s[0])):
        return 0
    return int(np.sum(s > tol * s[0]))


def _paper(system: str, config: dict[str, Any]) -> dict[str, Any]:
    return {"rank": experiment_system(system).rank, "config": config}


#: On the two-link chains (true rank r = 7) TLDR learns 2r = 14 features: more features than r
#: absorb what the learned ones miss of the true span (measured on the arm's ood split at K = 14:
#: 7 features 1.1e-2 rad after adaptation, 14 features 7.5e-3, the true regressor 6.6e-3).
_CHAIN = {
    "rank": 14,
    "config": {
        "hidden": (64, 64),
        "seed": 0,
        "steps": 3000,
        "lbfgs_steps": 300,
        "refine": "projected",
        "lbfgs_normalize": True,
    },
}

register_learner(
    LearnerSpec(
        name="tldr",
        config_cls=TLDRConfig,
        learner_cls=TLDR,
        rank_field="rank",
        description="task-linear deep representation y = V(x) w, Bayesian linear regression at adaptation",
        presets={
            # the paper's systems at their paper ranks. Projected L-BFGS in float64 fits the dipole's and
            # the acrobot's training tasks to a relative MSE of about 1e-6, which the identification needs
            # (the acrobot's training weights span a weakly excited direction, see docs/results); 2 x 8
            # cannot fit the acrobot's products such as cos q2 q1'', hence 2 x 32
            "dipole": _paper("dipole", {"lbfgs_steps": 3000, "refine": "projected", "dtype": "float64"}),
            "pendulum": _paper("pendulum", {"lbfgs_steps": 1000, "hidden": (16, 16)}),
            "acrobot": _paper(
                "acrobot", {"lbfgs_steps": 6000, "refine": "projected", "dtype": "float64", "hidden": (32, 32)}
            ),
            "arm": _paper("arm", {"lbfgs_steps": 1000, "hidden": (32, 32)}),
            # the control benchmark's envs (tldr-gym benchmark)
            "tldr_gym/Pendulum-v0": {
                "rank": 3,
                "config": {
                    "hidden": (32, 32),
                    "seed": 0,
                    "steps": 1500,
                    "lbfgs_steps": 300,
                    "refine": "projected",
                    "lbfgs_normalize": True,
                },
            },
            "tldr_gym/TwoLinkArm-v0": _CHAIN,
            "tldr_gym/Acrobot-v0": _CHAIN,
        },
    )
)


class TLDRRB(TLDR):
    """TLDR with the structure of rigid-body inverse dynamics (registered as "tldr-rb").

    The inputs are an n-joint chain's ``(sin q, cos q, q', q'')``; the network sees ``(sin q, cos q)``
    only and ``V(x) = A(q) + sum_j q''_j B_j(q) + sum_j q'_j D_j(q) + sum_{j<=k} q'_j q'_k C_jk(q)``,
    the form of ``M(q) q'' + C(q, q') q' + g(q) + B q'`` for any parameters (the structure Deep
    Lagrangian Networks exploit), so the features extrapolate exactly in ``q'`` and ``q''``. A model
    built for n joints refuses inputs of another width, naming both joint counts.
    """

    name = "tldr-rb"


#: the rigid-body-structured TLDR on the control benchmark's envs: 2r features (as tldr), 300 Adam
#: steps, 1500 projected L-BFGS steps on 2 x 64, then the last layer in closed form. Measured on the
#: arm (40 tasks x 400 rows, one core, issue 12): L-BFGS improves the fit much faster than Adam (2000
#: Adam + 300 L-BFGS reached a relative MSE of 2.5e-5, 300 + 1500 reached 5e-6 in half the time);
#: L-BFGS leaves the last layer far from its optimum, which the closed-form fit finds (2 x 32, rank
#: 14: 9e-7 -> 8e-10); rank 2r beats rank r (2 x 32 with the closed-form head, arm test sinusoids
#: in closed loop: 5e-5 rad at 14 features, 2.4e-4 at 7); 2 x 64 fits to 1.4e-11 in about 2 minutes
#: and halves the closed-loop error (2.3e-5, the true regressor 2.2e-5); float64 did not help
#: (docs/results/structured_tldr.md)
_RB_CONFIG = {
    "hidden": (64, 64),
    "seed": 0,
    "steps": 300,
    "lbfgs_steps": 1500,
    "refine": "projected",
    "lbfgs_normalize": True,
    "closed_form_head": True,
}


def _rb_env(rank: int, **config: Any) -> dict[str, Any]:
    return {"rank": rank, "config": {**_RB_CONFIG, **config}}


register_learner(
    LearnerSpec(
        name="tldr-rb",
        config_cls=TLDRConfig,
        learner_cls=TLDRRB,
        rank_field="rank",
        config_defaults={"structure": "rigid_body"},
        description="TLDR with rigid-body structure: V affine in q'', quadratic in q', networks on (sin q, cos q)",
        presets={
            # the paper's joint chains at their paper ranks (not the dipole: its inputs are no chain's).
            # On the acrobot's tau2 (9 tasks x 400 points, 2 x 32, one thread): about 1 minute to a
            # training relative MSE of 2e-7, 1.6e-6 relative test MSE at 3 shots (tldr's preset 9e-6)
            "pendulum": _paper("pendulum", {**_RB_CONFIG, "hidden": (16, 16)}),
            "acrobot": _paper("acrobot", {**_RB_CONFIG, "hidden": (32, 32)}),
            "arm": _paper("arm", {**_RB_CONFIG, "hidden": (32, 32)}),
            # the control benchmark's envs (tldr-gym benchmark)
            "tldr_gym/Pendulum-v0": _rb_env(6),
            "tldr_gym/TwoLinkArm-v0": _rb_env(14),
            "tldr_gym/Acrobot-v0": _rb_env(14),
        },
    )
)
