"""The three bounded controllers of the method, behind one interface."""

from .base import BoundedGains, Controller, ControlOutput, NonFiniteInput, budget_term
from .model_based import ModelBasedController, RigidBodyDynamics
from .neural import OutputFeedbackNN, StateFeedbackNN, has_network, has_observer

__all__ = [
    "BoundedGains",
    "ControlOutput",
    "Controller",
    "ModelBasedController",
    "NonFiniteInput",
    "OutputFeedbackNN",
    "RigidBodyDynamics",
    "StateFeedbackNN",
    "budget_term",
    "has_network",
    "has_observer",
]
