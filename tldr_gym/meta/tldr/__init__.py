"""TLDR: a task-linear deep representation ``y = V(x; theta) w``, adapted in closed form.

- :mod:`~tldr_gym.meta.tldr.config`: :class:`TLDRConfig`;
- :mod:`~tldr_gym.meta.tldr.network`: the feature network ``V(x; theta)`` (torch and NumPy columns,
  acceleration-affine blocks, rank truncation);
- :mod:`~tldr_gym.meta.tldr.trainers`: the loss, Adam (the paper's Algorithm 1, or DAIML) and the
  L-BFGS refinement (joint or by variable projection);
- :mod:`~tldr_gym.meta.tldr.adapter`: the Gaussian prior from the training weights and the posterior;
- :mod:`~tldr_gym.meta.tldr.learner`: the :class:`TLDR` learner composing them (registered as "tldr").
"""

from tldr_gym.meta.predictors import LinearPredictor
from tldr_gym.meta.tldr.config import INNER_MODES, REFINE_MODES, TLDRConfig
from tldr_gym.meta.tldr.learner import TLDR, infer_rank
from tldr_gym.meta.tldr.trainers import LBFGS_CHUNK

__all__ = ["INNER_MODES", "LBFGS_CHUNK", "REFINE_MODES", "TLDR", "LinearPredictor", "TLDRConfig", "infer_rank"]
