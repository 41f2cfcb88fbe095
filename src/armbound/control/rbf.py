"""Gaussian radial-basis-function network with the paper's sigma-modified adaptation law.

``phi_j(Z) = exp(-||Z - c_j||^2 / eta_j^2)`` for ``j = 1..l``, and per joint ``i`` the estimate
``psi_hat_i = theta_hat_i^T phi(Z)`` with the law (eq. 32)::

    theta_hat_i' = -gamma_i (phi(Z) z2_i + varsigma theta_hat_i)

The weights of all joints are one array ``theta`` of shape ``(n, l)``. phi is evaluated by the
compiled kernel the engines run (:func:`armbound.kernels.loop.rbf_phi`); the tests compare it
with its definition written out in NumPy (tests/oracles.py).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..kernels import arrays as _eq
from ..kernels import bundles
from ..kernels.loop import rbf_phi


@dataclass(frozen=True)
class RBFNetwork:
    """An RBF network over inputs ``Z in R^d`` with ``l`` nodes and ``n`` outputs.

    Attributes:
        centres: ``(l, d)`` node centres, in the units of ``Z``.
        eta2: ``(l,)`` squared widths ``eta_j^2``, in the units of ``Z`` squared.
        gamma: ``(n,)`` adaptation gains ``gamma_i`` (``Gamma_i = gamma_i I``).
        varsigma: sigma-modification leakage ``varsigma >= 0``.
        inputs, shift, scale, z_dim: the network reads ``(Z[inputs] - shift) / scale`` from a Z of
            ``z_dim`` entries (default: all of Z, unscaled).
        feedback: ``(n,)`` gains k_f [N m s/rad] of the feedback inside the bounded term (below).
        signal: what the law integrates: ``"z2"`` (the paper's (32)) or ``"tanh"``, tanh z2 (the
            same for small z2, but one pass with a large error writes a bounded amount into the
            weights, as K1 tanh z2 bounds the feedback).
        normalize: divide phi by its sum (a partition of unity: ||phi||^2 <= 1, so the
            adaptation rate gamma ||phi||^2 no longer depends on the number or width of nodes).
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
    inputs: np.ndarray | None = None
    shift: np.ndarray | None = None
    scale: np.ndarray | None = None
    z_dim: int | None = None
    normalize: bool = False
    signal: str = "z2"
    #: ``(n,)`` feedback gains k_f [N m s/rad] inside the controller's bounded term: it receives
    #: ``theta_i^T phi - k_f,i z2_i`` (None: 0, the paper's). Part of the design, not stored.
    feedback: np.ndarray | None = None

    if TYPE_CHECKING:  # set by __post_init__ (not fields at run time)
        _inv_eta2: np.ndarray = field(init=False)
        _levels: np.ndarray = field(init=False)  # only when grid_levels is not None

    def __post_init__(self) -> None:
        c = np.ascontiguousarray(self.centres, dtype=float)
        if c.ndim != 2:
            raise ValueError(f"centres must be (l, d), got shape {c.shape}")
        d = c.shape[1]
        sel = np.arange(d) if self.inputs is None else np.asarray(self.inputs, dtype=np.int64).reshape(-1)
        shift = np.zeros(d) if self.shift is None else np.asarray(self.shift, dtype=float).reshape(-1)
        scale = np.ones(d) if self.scale is None else np.asarray(self.scale, dtype=float).reshape(-1)
        zdim = d if self.z_dim is None else int(self.z_dim)
        if not (sel.shape == shift.shape == scale.shape == (d,)):
            raise ValueError(f"inputs, shift and scale must have {d} entries (the centres' dimension)")
        if np.any(sel < 0) or np.any(sel >= zdim):
            raise ValueError(f"inputs must index Z (0 .. {zdim - 1}), got {sel.tolist()}")
        if np.any(~np.isfinite(scale)) or np.any(scale <= 0):
            raise ValueError("scale must be finite and > 0")
        for name, v in (("inputs", sel), ("shift", shift), ("scale", scale), ("z_dim", zdim)):
            object.__setattr__(self, name, v)
        e = np.broadcast_to(np.asarray(self.eta2, dtype=float), (c.shape[0],)).copy()
        if np.any(np.isnan(e)) or np.any(e <= 0.0):
            raise ValueError("eta2 must be > 0 (inf: a node that is 1 everywhere)")
        g = np.asarray(self.gamma, dtype=float).reshape(-1)
        if np.any(g < 0.0) or not np.all(np.isfinite(g)):
            raise ValueError("gamma must be finite and >= 0")
        if not (np.isfinite(self.varsigma) and self.varsigma >= 0.0):
            raise ValueError("varsigma must be finite and >= 0")
        if self.feedback is not None:
            fb = np.asarray(self.feedback, dtype=float).reshape(-1)
            if fb.shape != g.shape or np.any(fb < 0.0) or not np.all(np.isfinite(fb)):
                raise ValueError(f"feedback must be {g.shape[0]} finite values >= 0")
            object.__setattr__(self, "feedback", fb)
        if self.signal not in ("z2", "tanh"):
            raise ValueError(f"signal must be 'z2' or 'tanh', got {self.signal!r}")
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
    ) -> RBFNetwork:
        """Centres on the tensor grid ``levels[0] x levels[1] x ...`` with one width."""
        lv = tuple(np.asarray(v, dtype=float).reshape(-1) for v in levels)
        centres = np.array(list(itertools.product(*lv)), dtype=float)
        return cls(centres, np.full(len(centres), float(eta2)), gamma, varsigma, lv)

    @classmethod
    def paper(cls, n: int, gamma: np.ndarray, varsigma: float, eta2: float = 1.0) -> RBFNetwork:
        """The paper's layout: centres on ``{-1, 1}^{4n}``, ``l = 2^{4n}``, one width ``eta^2``."""
        return cls.grid([np.array([-1.0, 1.0])] * (4 * n), eta2, gamma, varsigma)

    @classmethod
    def constant(cls, n: int, gamma: np.ndarray, varsigma: float, z_dim: int) -> RBFNetwork:
        """One node with ``phi = 1`` everywhere (an infinite width): ``psi_hat_i = theta_i`` and
        the law (32) becomes the leaky integral ``theta_i' = -gamma_i (z2_i + varsigma theta_i)``.
        It can represent no function of the state: the no-capacity twin of a network."""
        return cls(np.zeros((1, 1)), np.full(1, np.inf), gamma, varsigma, inputs=np.zeros(1, np.int64), z_dim=z_dim)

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
    def scaled(self, z: np.ndarray) -> np.ndarray:
        """The network's inputs ``(Z[inputs] - shift) / scale`` from the full ``Z``."""
        z = self._full_z(z)
        return (z[self.inputs] - self.shift) / self.scale

    def _full_z(self, z: np.ndarray) -> np.ndarray:
        """``z`` as a contiguous float vector, checked to be a full Z of ``z_dim`` entries."""
        z = np.ascontiguousarray(z, dtype=float).reshape(-1)
        if z.shape[0] != self.z_dim:
            raise ValueError(f"Z has {z.shape[0]} entries, the network expects {self.z_dim}")
        return z

    def kernel_net(self, n: int):
        """The network as the compiled kernels take it, with fresh buffers, for ``n`` joints'
        Z = [q, v, z1, z2, q_d, q_d'] (a :class:`armbound.kernels.bundles.Net`)."""
        assert self.inputs is not None and self.shift is not None and self.scale is not None  # __post_init__ sets them
        grid = self.grid_levels is not None
        return bundles.net(
            self.inputs,
            self.shift,
            1.0 / self.scale,
            self._levels if grid else np.zeros((1, 1)),
            np.zeros((1, 1)) if grid else self.centres,
            self._inv_eta2,
            grid,
            bool(self.normalize),
            n,
        )

    def phi(self, z: np.ndarray) -> np.ndarray:
        """Node activations ``phi(Z)``, shape ``(l,)``, each in ``(0, 1]``; ``z`` is the full Z."""
        z = self._full_z(z)
        # the kernel's buffers, made once and left out of pickles (__getstate__); the kernel holds
        # the GIL, so calls from several threads do not interleave in them
        net = self.__dict__.get("_net")
        if net is None:
            net = self.kernel_net(1)
            object.__setattr__(self, "_net", net)
        out = np.empty(self.n_nodes)
        rbf_phi(z, net, out, np.empty(self._levels.shape if self.grid_levels is not None else (1, 1)))
        return out

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k != "_net"}

    @staticmethod
    def output(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """``psi_hat = theta phi``: ``(n, l) @ (l,) -> (n,)``."""
        return theta @ phi

    def theta_dot(self, theta: np.ndarray, phi: np.ndarray, z2: np.ndarray) -> np.ndarray:
        """Adaptation law (32): ``-gamma_i (phi e_i + varsigma theta_i)`` with ``e = z2`` (the
        paper) or ``tanh z2`` (``signal = "tanh"``), shape ``(n, l)``."""
        s = _eq.law_signal(np.asarray(z2, dtype=float), self.signal == "tanh")
        return np.asarray(_eq.law_rate(theta, phi[None, :], s[:, None], self.gamma[:, None], self.varsigma))
