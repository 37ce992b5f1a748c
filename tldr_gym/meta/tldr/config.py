"""TLDR's hyper-parameters."""

from __future__ import annotations

from dataclasses import dataclass

from tldr_gym.meta.nets import check_activation, layer_sizes, torch_dtype
from tldr_gym.meta.validation import check_field_types, check_positive, check_positive_int

INNER_MODES = ("adam", "least_squares")
REFINE_MODES = ("joint", "projected")
STRUCTURES = ("generic", "rigid_body")


@dataclass
class TLDRConfig:
    """TLDR hyper-parameters (defaults: the paper's, 2 x 8 tanh, Adam, 5000 steps)."""

    rank: int | str = 2
    """number r of task weights, or "auto" to infer it from the singular values of the learned weights"""
    hidden: tuple[int, ...] = (8, 8)
    """hidden layer widths"""
    activation: str = "tanh"
    """hidden activation: tanh, relu or softplus"""
    steps: int = 5000
    """Adam steps of meta-training (full batch over all tasks)"""
    lr: float = 1e-2
    """Adam learning rate"""
    final_lr_ratio: float = 0.1
    """the learning rate decays exponentially to lr * final_lr_ratio at the last step (1 = constant)"""
    affine: bool = False
    """task-affine model y = V(x) w + v0(x), with v0 a shared task-independent feature"""
    inner: str = "adam"
    """"adam": Algorithm 1 (w_t are Adam parameters); "least_squares": the DAIML variant (w_t solved in the loop)"""
    inner_ridge: float = 1e-8
    """ridge of the in-loop least-squares solve, relative to the mean diagonal of V^T V"""
    weight_decay: float = 0.0
    """L2 penalty on the task weights w_t (Algorithm 1 only)"""
    prior_scale: float = 1.0
    """scale of the Gaussian prior covariance fitted to the training weights"""
    noise_var: float | None = None
    """observation noise variance for adaptation; None estimates it from the training residuals"""
    max_rank: int = 6
    """with rank="auto": the rank trained first, before truncation"""
    rank_tol: float = 1e-2
    """with rank="auto": keep singular values above rank_tol times the largest"""
    auto_weight_decay: float = 1e-4
    """with rank="auto": L2 penalty on w_t during the first phase (favours a low-rank W)"""
    auto_finetune_steps: int = 1000
    """with rank="auto": Adam steps after truncating to the inferred rank"""
    lbfgs_steps: int = 0
    """L-BFGS iterations after Adam (0 = the paper's Adam-only training); a cheap refinement of small nets"""
    lbfgs_history: int = 50
    """L-BFGS history size (curvature pairs kept)"""
    lbfgs_normalize: bool = False
    """divide the L-BFGS objective by its value at the start of the refinement. torch's L-BFGS
    keeps a curvature pair only if y^T s > 1e-10 (an absolute threshold), so once the relative
    MSE falls to about 1e-6 it stops updating its history and stalls; the normalised objective
    (same minimiser) keeps it updating"""
    balance_outputs: bool = False
    """weight each output's squared error in the meta-training loss by the inverse of its mean
    square over the training set, so that a small output (an elbow torque next to a shoulder
    torque) is fitted to the same relative accuracy as a large one. False: the plain MSE"""
    acceleration_inputs: int = 0
    """k > 0: the last k inputs are accelerations and ``V`` is affine in them,
    ``V(x) = G_0(s) + sum_j a_j G_j(s)`` with ``s`` the other inputs and one network giving every
    ``G_j``: the structure of rigid-body inverse dynamics, ``tau = M(q) q'' + h(q, q')``, for any
    parameters. 0: the paper's generic ``V(x)``"""
    velocity_inputs: int = 0
    """k > 0: the k inputs right before the acceleration inputs are velocities ``v`` and ``V`` is a
    quadratic polynomial in them, ``V(x) = G_0(s) + sum_j a_j G_j(s) + sum_j v_j D_j(s) +
    sum_{j<=k} v_j v_k C_jk(s)`` with ``s`` the remaining inputs (one network gives every block):
    rigid-body inverse dynamics, ``M(q) q'' + C(q, q') q' + g(q) + B q'``, is of this form. 0: no
    velocity structure"""
    structure: str = "generic"
    """"generic": the inputs are whatever the data hold and ``acceleration_inputs`` /
    ``velocity_inputs`` say which are structured; "rigid_body": the inputs are an n-joint chain's
    ``(sin q, cos q, q', q'')`` (4n columns) and both counts are n (0 in the config means n), so the
    network sees ``(sin q, cos q)`` only and ``V`` has the rigid-body form above; inputs of another
    width (another joint count) are refused"""
    refine: str = "joint"
    """L-BFGS refinement: "joint" over theta and the w_t; "projected" (variable projection) over theta
    only, the w_t solved by least squares on the current features at every evaluation"""
    closed_form_head: bool = False
    """fit the last layer in closed form (the hidden layers fixed) at the end of training (after
    L-BFGS; starting L-BFGS from it was measured worse: its large, cancelling weights slow L-BFGS
    down): per-task least squares on the last hidden features, reduced to rank r by an SVD, then
    ``head_sweeps`` sweeps of alternating least squares, in float64 (see ``Trainer.fit_head``).
    Not with ``affine``"""
    head_sweeps: int = 3
    """with ``closed_form_head``: the alternating least-squares sweeps after the SVD"""
    dtype: str = "float32"
    """torch dtype of meta-training (float32 is faster; adaptation is float64 NumPy either way)"""
    seed: int = 0
    """seed of the network and weight initialisation"""

    def __post_init__(self) -> None:
        check_field_types(self)
        torch_dtype(self.dtype)
        if self.rank != "auto":
            check_positive_int("rank", self.rank)
        self.hidden = tuple(self.hidden)
        layer_sizes(1, self.hidden, 1)
        check_activation(self.activation)
        check_positive_int("steps", self.steps, minimum=0)
        check_positive("lr", self.lr)
        check_positive("final_lr_ratio", self.final_lr_ratio)
        if self.inner not in INNER_MODES:
            raise ValueError(f"unknown inner mode {self.inner!r}; valid modes are {', '.join(INNER_MODES)}")
        if self.refine not in REFINE_MODES:
            raise ValueError(f"unknown refine mode {self.refine!r}; valid modes are {', '.join(REFINE_MODES)}")
        check_positive("inner_ridge", self.inner_ridge, allow_zero=True)
        check_positive("weight_decay", self.weight_decay, allow_zero=True)
        check_positive("prior_scale", self.prior_scale)
        if self.noise_var is not None:
            check_positive("noise_var", self.noise_var)
        check_positive_int("max_rank", self.max_rank)
        check_positive("rank_tol", self.rank_tol)
        check_positive("auto_weight_decay", self.auto_weight_decay, allow_zero=True)
        check_positive_int("auto_finetune_steps", self.auto_finetune_steps, minimum=0)
        check_positive_int("seed", self.seed, minimum=0)
        check_positive_int("lbfgs_steps", self.lbfgs_steps, minimum=0)
        check_positive_int("lbfgs_history", self.lbfgs_history)
        check_positive_int("acceleration_inputs", self.acceleration_inputs, minimum=0)
        check_positive_int("velocity_inputs", self.velocity_inputs, minimum=0)
        check_positive_int("head_sweeps", self.head_sweeps, minimum=0)
        if self.closed_form_head and self.affine:
            raise ValueError("closed_form_head needs affine = False (the bias column is not fitted in closed form)")
        if self.structure not in STRUCTURES:
            raise ValueError(f"unknown structure {self.structure!r}; valid structures are {', '.join(STRUCTURES)}")
