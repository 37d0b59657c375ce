"""Control laws for the true system: the local LQR law and the discrete feedback law."""

from .feedback import FeedbackLaw, LocalController, controller, local_controller
from .lqr import LQRController, linearize, lqr_controller, lqr_gain

__all__ = ["FeedbackLaw", "LQRController", "LocalController", "controller", "linearize",
           "local_controller", "lqr_controller", "lqr_gain"]
