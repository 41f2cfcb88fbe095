"""What a run needs, as :func:`armbound.sim.simulation.simulate` reads it: a run specification
that the simulation layer owns. A gains file's :class:`armbound.io.build.Setup` is one (its
``simulation`` the file's validated ``[simulation]`` section); code that builds a run by hand
may pass any object with these attributes. The simulation layer imports nothing of the
gains-file layer."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from ..control import Controller
    from .plant import PinocchioPlant


class SimulationSettings(Protocol):
    """The integration and measurement settings a run reads (a gains file's ``[simulation]``;
    docs/gains-file.md gives each key's meaning and default)."""

    @property
    def duration(self) -> float:
        """Simulated time [s]."""

    @property
    def engine(self) -> str:
        """``"implicit"`` (RODAS4), ``"fast"`` (Dormand-Prince) or ``"scipy"``."""

    @property
    def method(self) -> str:
        """scipy's method for the scipy engine (RK45, DOP853, RK23)."""

    @property
    def accuracy(self) -> float | None:
        """[rad] or [m]: the accuracy asked for (None: rtol and atol as given)."""

    @property
    def rtol(self) -> float:
        """Relative tolerance."""

    @property
    def atol(self) -> float:
        """Absolute tolerance."""

    @property
    def output_dt(self) -> float:
        """Recording interval [s]."""

    @property
    def max_step(self) -> float:
        """Largest step [s]."""

    @property
    def mode(self) -> str:
        """``"continuous"`` or ``"sampled"``."""

    @property
    def control_rate(self) -> float:
        """Sampled mode: the controller's rate [Hz]."""

    @property
    def velocity(self) -> str | None:
        """Sampled mode: ``"measured"``, ``"difference"`` or ``"observer"`` (None: the controller's)."""

    @property
    def velocity_filter(self) -> float | None:
        """Sampled mode: the difference filter's time constant [s] (None: two periods)."""

    @property
    def quantization_q(self) -> float:
        """Sampled mode: the encoder's resolution [rad] or [m] (0: none)."""

    @property
    def delay_samples(self) -> int:
        """Sampled mode: how many periods late a measurement reaches the controller."""

    @property
    def delay_compensation(self) -> bool:
        """Sampled mode: the reference evaluated at the measurement's time."""

    @property
    def noise_q(self) -> float:
        """Sampled mode: the standard deviation of the noise on q [rad] or [m]."""

    @property
    def seed(self) -> int:
        """Sampled mode: the noise's seed."""

    @property
    def limit_margin(self) -> float:
        """How far past a joint limit the run goes on [rad] or [m]."""

    @property
    def velocity_cap(self) -> float | None:
        """The largest velocity the run accepts [rad/s] or [m/s] (None: the URDF's)."""


class RunSpec(Protocol):
    """A run: the plant, the controller, the initial state and the settings."""

    @property
    def name(self) -> str:
        """The run's name."""

    @property
    def source(self) -> Path | None:
        """The gains file it came from (None: built in code)."""

    @property
    def plant(self) -> PinocchioPlant:
        """The simulated robot."""

    @property
    def controller(self) -> Controller:
        """The controller."""

    @property
    def q0(self) -> np.ndarray:
        """Initial joint positions [rad] / [m]."""

    @property
    def dq0(self) -> np.ndarray:
        """Initial joint velocities [rad/s] / [m/s]."""

    @property
    def simulation(self) -> SimulationSettings:
        """The integration and measurement settings."""
