"""Reference trajectories ``x_d(t)`` with analytic first and second derivatives."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np


class ReferenceSample(NamedTuple):
    """Reference at one time: position, velocity, acceleration (joint units: [rad] or [m])."""

    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray


class Reference(Protocol):
    """A joint-space reference trajectory."""

    n: int

    def __call__(self, t: float) -> ReferenceSample: ...


@dataclass(frozen=True)
class Sinusoid:
    """Per-joint ``q_d,i(t) = a_i sin(w_i t + phase_i) + offset_i``.

    Attributes:
        amplitude: ``a`` [rad] or [m] per joint.
        omega: ``w`` [rad/s] per joint.
        phase: [rad] per joint.
        offset: [rad] or [m] per joint.
    """

    amplitude: np.ndarray
    omega: np.ndarray
    phase: np.ndarray
    offset: np.ndarray

    def __post_init__(self) -> None:
        arrs = [np.asarray(getattr(self, k), dtype=float).reshape(-1)
                for k in ("amplitude", "omega", "phase", "offset")]
        n = arrs[0].shape[0]
        if any(a.shape[0] != n for a in arrs):
            raise ValueError("amplitude, omega, phase and offset must have the same length")
        for k, a in zip(("amplitude", "omega", "phase", "offset"), arrs):
            object.__setattr__(self, k, a)

    @property
    def n(self) -> int:
        return self.amplitude.shape[0]

    def __call__(self, t: float) -> ReferenceSample:
        arg = self.omega * t + self.phase
        s, c = np.sin(arg), np.cos(arg)
        a, w = self.amplitude, self.omega
        return ReferenceSample(a * s + self.offset, a * w * c, -a * w * w * s)

    def shifted(self, t0: float) -> "Sinusoid":
        """The same reference started at ``t0`` [s]: ``shifted(t0)(t) = self(t0 + t)`` (exactly, up
        to rounding: only the phases change)."""
        return Sinusoid(self.amplitude, self.omega, self.phase + self.omega * float(t0), self.offset)

    def period(self, rtol: float = 1e-9, max_ratio: int = 64) -> float | None:
        """The common period [s] of the joints that move, ``None`` when their frequencies are not
        in a ratio of integers up to ``max_ratio`` (a quasi-periodic reference)."""
        w = np.abs(self.omega[self.amplitude != 0.0])
        if w.size == 0:
            return None
        base = 2.0 * np.pi / w  # each joint's period
        for k in range(1, max_ratio + 1):  # the smallest multiple of the first period that all share
            p = k * base[0]
            m = p / base
            if np.all(np.abs(m - np.round(m)) <= rtol * np.maximum(m, 1.0)):
                return float(p)
        return None


def paper_reference() -> Sinusoid:
    """The paper's ``x_d = [0.5 sin t, 0.6 cos t, 0.7 sin t]`` (cos t = sin(t + pi/2))."""
    return Sinusoid(
        amplitude=np.array([0.5, 0.6, 0.7]),
        omega=np.ones(3),
        phase=np.array([0.0, np.pi / 2, 0.0]),
        offset=np.zeros(3),
    )
