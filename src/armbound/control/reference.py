"""Reference trajectories ``x_d(t)`` with analytic first and second derivatives."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol, TypeAlias

import numpy as np

from ..kernels.loop import reference_table


class ReferenceSample(NamedTuple):
    """Reference at one time: position, velocity, acceleration (joint units: [rad] or [m])."""

    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray


class Reference(Protocol):
    """A joint-space reference trajectory."""

    n: int

    def __call__(self, t: float) -> ReferenceSample:
        """``q_d``, ``q_d'`` and ``q_d''`` at ``t`` [s]."""
        ...


#: The compiled kernels' reference arguments: ``(amplitude, omega, phase, offset, knots, coeffs,
#: cycle)``; knots and coeffs are empty for a sinusoid.
KernelReference: TypeAlias = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]


def evaluate(args: KernelReference, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(q_d, q_d', q_d'')`` at the times ``t`` [s] (``(len(t), n)`` each) of the reference with
    the kernels' arguments ``args``, by the compiled kernel the engines run."""
    ts = np.ascontiguousarray(np.atleast_1d(np.asarray(t, dtype=float)))
    n = args[0].shape[0]
    q, dq, ddq = np.empty((ts.shape[0], n)), np.empty((ts.shape[0], n)), np.empty((ts.shape[0], n))
    reference_table(ts, *args, q, dq, ddq)
    return q, dq, ddq


def _at(args: KernelReference, t: float) -> ReferenceSample:
    q, dq, ddq = evaluate(args, t)
    return ReferenceSample(q[0], dq[0], ddq[0])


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
        arrs = [
            np.asarray(getattr(self, k), dtype=float).reshape(-1) for k in ("amplitude", "omega", "phase", "offset")
        ]
        n = arrs[0].shape[0]
        if any(a.shape[0] != n for a in arrs):
            raise ValueError("amplitude, omega, phase and offset must have the same length")
        for k, a in zip(("amplitude", "omega", "phase", "offset"), arrs):
            object.__setattr__(self, k, a)

    @property
    def n(self) -> int:
        """The number of joints."""
        return self.amplitude.shape[0]

    def __call__(self, t: float) -> ReferenceSample:
        """``q_d``, ``q_d'`` and ``q_d''`` at ``t`` [s] (the compiled kernels' evaluation)."""
        return _at(self.kernel_args(), t)

    def shifted(self, t0: float) -> Sinusoid:
        """The same reference started at ``t0`` [s]: ``shifted(t0)(t) = self(t0 + t)`` (exactly, up
        to rounding: only the phases change)."""
        return Sinusoid(self.amplitude, self.omega, self.phase + self.omega * float(t0), self.offset)

    def kernel_args(self) -> KernelReference:
        """The compiled kernels' reference arguments: ``(amplitude, omega, phase, offset, knots,
        coeffs, cycle)``, with no segments (empty: the kernels then evaluate the sinusoid exactly)."""
        return (self.amplitude, self.omega, self.phase, self.offset, np.zeros(0), np.zeros((0, self.n, 6)), 0.0)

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


#: Polynomial degree of every segment of a :class:`Piecewise` reference (quintic: C2 joins).
DEGREE = 5


@dataclass(frozen=True)
class Piecewise:
    """A joint reference made of polynomial segments, C2 where the constructors join them.

    Segment ``k`` covers ``[knots[k], knots[k+1]]``; on it joint ``i`` follows
    ``q_d,i = sum_p coeffs[k, i, p] u^(5 - p)``, ``u = t - knots[k]`` [s]. Before the first knot
    the reference rests at its first point and after the last at its last point (q_d' = q_d'' = 0),
    unless ``cycle`` [s] is set: then it repeats with that period (``cycle = knots[-1] - knots[0]``).

    Attributes:
        knots: ``(m + 1,)`` increasing times [s].
        coeffs: ``(m, n, 6)``, in joint units per power of [s].
        cycle: the period [s] of a repeating reference, or ``None``.
    """

    knots: np.ndarray
    coeffs: np.ndarray
    cycle: float | None = None

    def __post_init__(self) -> None:
        k = np.ascontiguousarray(self.knots, dtype=float).reshape(-1)
        c = np.ascontiguousarray(self.coeffs, dtype=float)
        if k.size < 2 or c.ndim != 3 or c.shape[0] != k.size - 1 or c.shape[2] != DEGREE + 1:
            raise ValueError(f"knots (m + 1,) and coeffs (m, n, {DEGREE + 1}) expected, got {k.shape} and {c.shape}")
        if not (np.all(np.isfinite(k)) and np.all(np.isfinite(c)) and np.all(np.diff(k) > 0)):
            raise ValueError("knots must increase and every value be finite")
        if self.cycle is not None and not np.isclose(self.cycle, k[-1] - k[0], rtol=1e-12, atol=0.0):
            raise ValueError(f"cycle = {self.cycle} must be knots[-1] - knots[0] = {k[-1] - k[0]}")
        object.__setattr__(self, "knots", k)
        object.__setattr__(self, "coeffs", c)

    @property
    def n(self) -> int:
        """The number of joints."""
        return self.coeffs.shape[1]

    @property
    def duration(self) -> float:
        """[s] from the first knot to the last."""
        return float(self.knots[-1] - self.knots[0])

    def period(self) -> float | None:
        """The period [s] of a repeating reference, else ``None``."""
        return self.cycle

    def shifted(self, t0: float) -> Piecewise:
        """The same reference started at ``t0`` [s]: ``shifted(t0)(t) = self(t0 + t)``."""
        return Piecewise(self.knots - float(t0), self.coeffs, self.cycle)

    def __call__(self, t: float) -> ReferenceSample:
        """``q_d``, ``q_d'`` and ``q_d''`` at ``t`` [s] (the compiled kernels' evaluation)."""
        return _at(self.kernel_args(), t)

    def kernel_args(self) -> KernelReference:
        """The compiled kernels' reference arguments: ``(amplitude, omega, phase, offset,
        knots, coeffs, cycle)``, the sinusoid's four unused (zeros), cycle 0 for none."""
        z = np.zeros(self.n)
        return z, z, z, z, self.knots, self.coeffs, float(self.cycle or 0.0)

    @classmethod
    def hermite(cls, t, q, dq, ddq, cycle: float | None = None) -> Piecewise:
        """The quintic through ``(t_k, q_k, q_k', q_k'')`` (``(K,)`` and ``(K, n)`` arrays): each
        segment matches position, velocity and acceleration at both ends, so the whole is C2 and
        reproduces any quintic exactly."""
        t = np.asarray(t, dtype=float)
        q, dq, ddq = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (q, dq, ddq))
        h = np.diff(t)[:, None]
        p0, v0, a0, p1, v1, a1 = q[:-1], dq[:-1], ddq[:-1], q[1:], dq[1:], ddq[1:]
        # q(u) = p0 + v0 u + a0/2 u^2 + c3 u^3 + c4 u^4 + c5 u^5, the end conditions solved
        d = p1 - p0 - v0 * h - 0.5 * a0 * h**2
        e = v1 - v0 - a0 * h
        f = a1 - a0
        c3 = (10.0 * d - 4.0 * e * h + 0.5 * f * h**2) / h**3
        c4 = (-15.0 * d + 7.0 * e * h - f * h**2) / h**4
        c5 = (6.0 * d - 3.0 * e * h + 0.5 * f * h**2) / h**5
        coeffs = np.stack([c5, c4, c3, 0.5 * a0, v0, p0], axis=2)
        return cls(t, coeffs, cycle)

    @classmethod
    def from_ppoly(cls, x, c, cycle: float | None = None) -> Piecewise:
        """From scipy's piecewise-polynomial layout: breakpoints ``x`` (m + 1,) and ``c``
        ``(k, m, n)`` with k <= 6 powers, highest first (CubicSpline.c, PPoly.c)."""
        c = np.asarray(c, dtype=float)
        pad = np.zeros((DEGREE + 1 - c.shape[0], *c.shape[1:]))
        return cls(np.asarray(x, dtype=float), np.moveaxis(np.concatenate([pad, c]), 0, 2), cycle)


def tabulate(reference, duration: float, step: float = 1e-2) -> Piecewise:
    """A user's reference (anything with ``n`` and ``__call__(t) -> (q, dq, ddq)``) as the
    quintic Hermite through its samples every ``step`` [s] over ``[0, duration]``: C2, and within
    ``O(step^6)`` of it (exact on polynomials up to degree 5)."""
    k = max(2, int(np.ceil(duration / step)) + 1)
    t = np.linspace(0.0, duration, k)
    rows = [reference(float(tk)) for tk in t]
    q, dq, ddq = (np.array([np.asarray(r[j], dtype=float) for r in rows]) for j in range(3))
    return Piecewise.hermite(t, q, dq, ddq)


def kernel_reference(reference, duration: float) -> KernelReference:
    """The kernels' reference arguments for any reference: its own ``kernel_args()``, or those
    of its :func:`tabulate` over ``[0, duration]`` [s] (with 1 s to spare)."""
    if hasattr(reference, "kernel_args"):
        return reference.kernel_args()
    return tabulate(reference, duration + 1.0).kernel_args()


def sample(reference, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(q_d, q_d', q_d'')`` of any reference at the times ``t`` [s], ``(len(t), n)`` each
    (in one compiled call for a sinusoid or a piecewise reference)."""
    t = np.asarray(t, dtype=float)
    if isinstance(reference, (Sinusoid, Piecewise)):
        return evaluate(reference.kernel_args(), t)
    rows = [reference(float(tk)) for tk in t]
    q, dq, ddq = (np.array([np.asarray(r[j], dtype=float) for r in rows]).reshape(len(t), -1) for j in range(3))
    return q, dq, ddq


def scaling_of(reference, span: float, samples: int = 2000):
    """``(centre, half_range, speed)`` per joint of the reference over ``[0, span]`` [s]: for a
    sinusoid exactly (offset, |amplitude|, |amplitude omega|), else from samples: the middle and
    half the range of q_d, and the largest |q_d'|."""
    if isinstance(reference, Sinusoid):
        a = np.abs(reference.amplitude)
        return reference.offset, a, a * np.abs(reference.omega)
    t = np.linspace(0.0, span, samples)
    if isinstance(reference, Piecewise):
        t = np.union1d(t, reference.knots[(reference.knots >= 0.0) & (reference.knots <= span)])
    q, dq, _ = sample(reference, t)
    lo, hi = q.min(axis=0), q.max(axis=0)
    return 0.5 * (lo + hi), 0.5 * (hi - lo), np.abs(dq).max(axis=0)


def slowest_period(reference, span: float) -> float:
    """[s] the period of the slowest moving joint of a sinusoid; 2 pi s for any other reference
    (the period of a 1 rad/s sinusoid: the reference layout then has the same centre density)."""
    if isinstance(reference, Sinusoid):
        w = np.abs(reference.omega[reference.amplitude != 0.0])
        return 2.0 * np.pi / w.min() if w.size else span
    return 2.0 * np.pi
