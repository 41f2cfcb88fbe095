"""Gaussian radial-basis-function network with the paper's sigma-modified adaptation law.

``phi_j(Z) = exp(-||Z - c_j||^2 / eta_j^2)`` for ``j = 1..l``, and per joint ``i`` the estimate
``psi_hat_i = theta_hat_i^T phi(Z)`` with the law (eq. 32)::

    theta_hat_i' = -gamma_i (phi(Z) z2_i + varsigma theta_hat_i)

The weights of all joints are one array ``theta`` of shape ``(n, l)``. Everything is vectorised
over the nodes; no Python loop runs per node.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class RBFNetwork:
    """An RBF network over inputs ``Z in R^d`` with ``l`` nodes and ``n`` outputs.

    Attributes:
        centres: ``(l, d)`` node centres, in the units of ``Z``.
        eta2: ``(l,)`` squared widths ``eta_j^2``, in the units of ``Z`` squared.
        gamma: ``(n,)`` adaptation gains ``gamma_i`` (``Gamma_i = gamma_i I``).
        varsigma: sigma-modification leakage ``varsigma >= 0``.
        grid_levels: when the centres are the full tensor grid of these per-dimension levels
            (ordered as :func:`itertools.product`, the same number of levels per input) and
            ``eta2`` is one value, ``phi`` is the Kronecker product of ``d`` small vectors; it is
            then evaluated that way, equal to the direct sum up to rounding.
    """

    centres: np.ndarray
    eta2: np.ndarray
    gamma: np.ndarray
    varsigma: float
    grid_levels: tuple[np.ndarray, ...] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        c = np.ascontiguousarray(self.centres, dtype=float)
        if c.ndim != 2:
            raise ValueError(f"centres must be (l, d), got shape {c.shape}")
        e = np.broadcast_to(np.asarray(self.eta2, dtype=float), (c.shape[0],)).copy()
        if np.any(~np.isfinite(e)) or np.any(e <= 0.0):
            raise ValueError("eta2 must be finite and > 0")
        g = np.asarray(self.gamma, dtype=float).reshape(-1)
        if np.any(g < 0.0) or not np.all(np.isfinite(g)):
            raise ValueError("gamma must be finite and >= 0")
        if not (np.isfinite(self.varsigma) and self.varsigma >= 0.0):
            raise ValueError("varsigma must be finite and >= 0")
        object.__setattr__(self, "centres", c)
        object.__setattr__(self, "eta2", e)
        object.__setattr__(self, "gamma", g)
        object.__setattr__(self, "_inv_eta2", 1.0 / e)
        if self.grid_levels is not None:
            lv = [np.asarray(v, dtype=float) for v in self.grid_levels]
            if not np.all(e == e[0]) or len({len(v) for v in lv}) != 1 or len(lv) != c.shape[1]:
                object.__setattr__(self, "grid_levels", None)
            else:
                object.__setattr__(self, "_levels", np.array(lv))

    # -- construction -----------------------------------------------------------------------
    @classmethod
    def grid(
        cls,
        levels: list[np.ndarray] | tuple[np.ndarray, ...],
        eta2: float,
        gamma: np.ndarray,
        varsigma: float,
    ) -> "RBFNetwork":
        """Centres on the tensor grid ``levels[0] x levels[1] x ...`` with one width."""
        lv = tuple(np.asarray(v, dtype=float).reshape(-1) for v in levels)
        centres = np.array(list(itertools.product(*lv)), dtype=float)
        return cls(centres, np.full(len(centres), float(eta2)), gamma, varsigma, lv)

    @classmethod
    def paper(cls, n: int, gamma: np.ndarray, varsigma: float, eta2: float = 1.0) -> "RBFNetwork":
        """The paper's layout: centres on ``{-1, 1}^{4n}``, ``l = 2^{4n}``, one width ``eta^2``."""
        return cls.grid([np.array([-1.0, 1.0])] * (4 * n), eta2, gamma, varsigma)

    # -- sizes ------------------------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        """Number of nodes ``l``."""
        return self.centres.shape[0]

    @property
    def n_inputs(self) -> int:
        """Input dimension ``d``."""
        return self.centres.shape[1]

    @property
    def n_outputs(self) -> int:
        """Number of outputs ``n`` (joints)."""
        return self.gamma.shape[0]

    # -- evaluation -------------------------------------------------------------------------
    def phi(self, z: np.ndarray) -> np.ndarray:
        """Node activations ``phi(Z)``, shape ``(l,)``, each in ``(0, 1]``."""
        z = np.asarray(z, dtype=float).reshape(-1)
        if z.shape[0] != self.n_inputs:
            raise ValueError(f"Z has {z.shape[0]} entries, the network expects {self.n_inputs}")
        if self.grid_levels is not None:
            lv = self._levels
            f = np.exp(-((z[:, None] - lv) ** 2) * self._inv_eta2[0])  # (d, m) factors
            return _kron_rows(f)
        d2 = np.sum((self.centres - z) ** 2, axis=1)
        return np.exp(-d2 * self._inv_eta2)

    def phi_direct(self, z: np.ndarray) -> np.ndarray:
        """``phi(Z)`` by the direct sum over nodes (reference for the grid evaluation)."""
        z = np.asarray(z, dtype=float).reshape(-1)
        d2 = np.sum((self.centres - z) ** 2, axis=1)
        return np.exp(-d2 * self._inv_eta2)

    @staticmethod
    def output(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """``psi_hat = theta phi``: ``(n, l) @ (l,) -> (n,)``."""
        return theta @ phi

    def theta_dot(self, theta: np.ndarray, phi: np.ndarray, z2: np.ndarray) -> np.ndarray:
        """Adaptation law (32): ``-gamma_i (phi z2_i + varsigma theta_i)``, shape ``(n, l)``."""
        g = self.gamma[:, None]
        return -g * (np.multiply.outer(z2, phi) + self.varsigma * theta)


def _kron_rows(f: np.ndarray) -> np.ndarray:
    """Kronecker product of the rows of ``f`` (``f[0] kron f[1] kron ...``), split in balanced
    halves so that every outer product has long inner loops."""
    if f.shape[0] == 1:
        return f[0]
    h = f.shape[0] // 2
    return (_kron_rows(f[:h])[:, None] * _kron_rows(f[h:])).reshape(-1)
