"""armbound: bounded tracking control of robot manipulators with neural-network learning.

The controllers keep every joint torque inside bounds computed from their gains, whatever the
state; the adaptive ones learn the unknown dynamics online with an RBF network.
"""

from .controllers import (
    BoundedGains,
    Controller,
    ModelBasedController,
    OutputFeedbackNN,
    StateFeedbackNN,
)
from .errors import ArmboundError, ConfigError, InputError, RunError
from .observer import HighGainObserver
from .rbf import RBFNetwork
from .reference import Piecewise, ReferenceSample, Sinusoid, paper_reference, tabulate

__version__ = "0.1.0"

# Names that need Pinocchio are imported on first use, so that importing the model-free parts
# (armbound.controllers, armbound.rbf, ...) never loads a dynamics library.
_LAZY = {"Setup": "build", "build": "build", "load": "build", "setup_from_parts": "build",
         "PinocchioPlant": "plant", "robot_urdf": "robots", "compute_metrics": "results",
         "figures": "plots",
         "simulate": "simulation", "SimulationResult": "simulation"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = [
    "ArmboundError",
    "InputError",
    "RunError",
    "Piecewise",
    "ReferenceSample",
    "tabulate",
    "BoundedGains",
    "ConfigError",
    "Controller",
    "HighGainObserver",
    "ModelBasedController",
    "OutputFeedbackNN",
    "PinocchioPlant",
    "RBFNetwork",
    "Setup",
    "compute_metrics",
    "figures",
    "robot_urdf",
    "setup_from_parts",
    "SimulationResult",
    "Sinusoid",
    "StateFeedbackNN",
    "build",
    "load",
    "paper_reference",
    "simulate",
]
