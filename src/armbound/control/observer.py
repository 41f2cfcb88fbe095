"""High-gain observer for the joint velocities (paper eq. 41-42, typo corrected).

Per joint::

    rho pi1' = pi2
    rho pi2' = -lambda1 pi2 - pi1 + x1
    x2_hat   = pi2 / rho

so that ``pi1 = x1 / (rho^2 s^2 + lambda1 rho s + 1)`` and ``x2_hat = s pi1``: a filtered
derivative of ``x1`` whose poles are the roots of ``s^2 + lambda1 s + 1`` scaled by ``1/rho``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kernels import arrays as _eq
from ..kernels.loop import observer_rates


@dataclass(frozen=True)
class HighGainObserver:
    """Attributes:
    lambda1: damping coefficient (``s^2 + lambda1 s + 1`` Hurwitz needs ``lambda1 > 0``).
    rho: small time scale [s], one value or one per joint.
    """

    lambda1: float
    rho: float | np.ndarray

    def __post_init__(self) -> None:
        if not (np.isfinite(self.lambda1) and self.lambda1 > 0.0):
            raise ValueError(f"lambda1 must be > 0, got {self.lambda1}")
        r = np.asarray(self.rho, dtype=float)
        if r.ndim > 1 or not (np.all(np.isfinite(r)) and np.all(r > 0.0)):
            raise ValueError(f"rho must be > 0 (one value or one per joint), got {self.rho}")
        object.__setattr__(self, "rho", float(r) if r.ndim == 0 else r.copy())

    def rho_per_joint(self, n: int) -> np.ndarray:
        """``rho`` [s] as ``n`` values, one per joint (a new array)."""
        return np.broadcast_to(np.asarray(self.rho, dtype=float), (n,)).copy()

    def estimate(self, pi2: np.ndarray) -> np.ndarray:
        """Velocity estimate ``x2_hat = pi2 / rho`` [rad/s] or [m/s]."""
        return np.asarray(_eq.observer_estimate(np.asarray(pi2, dtype=float), self.rho))

    def derivative(self, pi1: np.ndarray, pi2: np.ndarray, x1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(pi1', pi2')`` for the measured position ``x1``."""
        x1 = np.ascontiguousarray(x1, dtype=float)
        n = x1.shape[0]
        d1, d2 = np.empty(n), np.empty(n)
        c = np.ascontiguousarray
        observer_rates(c(pi1, dtype=float), c(pi2, dtype=float), x1, float(self.lambda1), self.rho_per_joint(n), d1, d2)
        return d1, d2

    def matrices(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B)`` per joint of the linear dynamics ``pi' = A pi + B x1`` with ``pi = (pi1,
        pi2)``, shapes ``(n, 2, 2)`` and ``(n, 2)``: :meth:`derivative` evaluated at unit inputs,
        so the sampled controller's exact discretisation uses the same equation."""
        e, o = np.ones(n), np.zeros(n)
        a = np.empty((n, 2, 2))
        a[:, :, 0] = np.stack(self.derivative(e, o, o), axis=1)
        a[:, :, 1] = np.stack(self.derivative(o, e, o), axis=1)
        b = np.stack(self.derivative(o, o, e), axis=1)
        return a, b
