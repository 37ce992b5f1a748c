"""Controllers: computed torque and collocated PFL driven by online-adapted models, and baselines.

- :mod:`~tldr_gym.controllers.gains`: error-dynamics gains from python-control.
- :mod:`~tldr_gym.controllers.tracking`: :class:`TrackingController` (computed torque, PFL, PD,
  and the PD fallback for non-finite torques).
- :mod:`~tldr_gym.controllers.adaptation`: online models (fixed, oracle, least squares + RLS,
  gradient-step learners).
- :mod:`~tldr_gym.controllers.baselines`: the classical methods' controllers for an env.
- :mod:`~tldr_gym.controllers.learned`: a meta-learned model as an adaptive controller.
"""

from tldr_gym.controllers.adaptation import (
    FixedModel,
    GradientModel,
    LinearRLSModel,
    OnlineModel,
    TrueModel,
)
from tldr_gym.controllers.gains import GAIN_METHODS, Gains, design_gains
from tldr_gym.controllers.learned import adaptive_controller, gradient_model, online_model, tldr_model
from tldr_gym.controllers.models import LinearPredictor, TorqueFunction
from tldr_gym.controllers.tracking import LAWS, TrackingController, default_pd_gains

__all__ = [
    "GAIN_METHODS",
    "LAWS",
    "FixedModel",
    "Gains",
    "GradientModel",
    "LinearPredictor",
    "LinearRLSModel",
    "OnlineModel",
    "TorqueFunction",
    "TrackingController",
    "TrueModel",
    "adaptive_controller",
    "default_pd_gains",
    "design_gains",
    "gradient_model",
    "online_model",
    "tldr_model",
]
