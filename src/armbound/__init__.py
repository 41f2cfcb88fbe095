"""armbound: bounded tracking control of robot manipulators with neural-network learning.

The controllers keep every joint torque inside bounds computed from their gains, whatever the
state; the adaptive ones learn the unknown dynamics online with an RBF network.
"""

from .errors import ArmboundError, ConfigError, InputError, RunError

__version__ = "0.1.0"

# Every public name is imported on first use: `import armbound` loads neither numba nor
# pinocchio, and importing the model-free parts (armbound.control) never loads a dynamics library.
_LAZY = {
    "BoundedGains": "control",
    "Controller": "control",
    "ModelBasedController": "control",
    "OutputFeedbackNN": "control",
    "StateFeedbackNN": "control",
    "HighGainObserver": "control.observer",
    "RBFNetwork": "control.rbf",
    "Piecewise": "control.reference",
    "ReferenceSample": "control.reference",
    "Sinusoid": "control.reference",
    "paper_reference": "control.reference",
    "tabulate": "control.reference",
    "Setup": "io.build",
    "build": "io.build",
    "load": "io.build",
    "setup_from_parts": "io.build",
    "PinocchioPlant": "sim.plant",
    "robot_urdf": "sim.robots",
    "compute_metrics": "studies.metrics",
    "figures": "viz.plots",
    "simulate": "sim.simulation",
    "SimulationResult": "sim.simulation",
}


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
