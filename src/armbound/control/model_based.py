"""Model-based bounded control, paper eq. (23)-(25): the with-model reference.

``f = G(q) + C(q, q') alpha + M(q) alpha'`` with
``alpha' = -diag(dA/dz1) (x2 - x_d') + x_d''``, evaluated by the compiled kernel the implicit
engine runs (:func:`armbound.kernels.loop.mb_torque_at`), with the reference sampled here. The
paper writes the compensation as ``B tanh(B^-1 psi)`` with ``psi_i = B_i arctanh(f_i / B_i)``,
which equals ``f_i`` while ``mu_i^- < f_i < mu_i^+`` and is undefined beyond; it is computed
here as ``f`` clipped into ``[mu_i^-, mu_i^+]``: identical where the paper's expression is
defined, saturating where the model asks for more than the budget.

The model is given through :class:`RigidBodyDynamics`; this module does not know where it comes
from (the Pinocchio plant implements it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..kernels import bundles
from ..kernels.loop import mb_torque_at
from .base import Controller, ControlOutput, NonFiniteInput


class RigidBodyDynamics(Protocol):
    """``M(q) q'' + C(q, q') q' + G(q) = tau``."""

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """``M(q)``, symmetric positive definite, [kg m^2] / [kg]."""

    def coriolis_matrix(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """``C(q, q')`` with ``M' - 2C`` skew-symmetric."""

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """``G(q)`` [N m] or [N]."""


@dataclass
class ModelBasedController(Controller):
    """Eq. (23) with ``psi`` from the known model."""

    model: RigidBodyDynamics | None = None
    kind = "model_based"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.model is None:
            raise ValueError("the model-based controller needs a model (M, C, G)")
        g = self.gains
        # the reference is sampled in Python and passed in: the kernel's own is not read
        self._law = bundles.law(
            g.K, g.K1, g.mu_plus, g.mu_minus, bundles.NO_REFERENCE(self.n), K0=g.K0, z1_scale=g.z1_scale
        )

    def evaluate(self, t, q, dq, xc) -> ControlOutput:
        """Eq. (23) at ``t`` [s]: the torque from the model's M, C and G, compiled (no internal state)."""
        self.check_inputs(t, q, dq)
        m = self.model
        assert m is not None  # __post_init__ refuses None
        n = self.n
        q, dq = np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(dq, dtype=float)
        qd, dqd, ddqd = (np.ascontiguousarray(a, dtype=float) for a in self.reference(t))
        tau, z1, z2 = np.empty(n), np.empty(n), np.empty(n)
        M = np.ascontiguousarray(m.mass_matrix(q), dtype=float)
        C = np.ascontiguousarray(m.coriolis_matrix(q, dq), dtype=float)
        G = np.ascontiguousarray(m.gravity(q), dtype=float)
        if not mb_torque_at(q, dq, qd, dqd, ddqd, M, C, G, self._law, tau, z1, z2):
            raise NonFiniteInput(f"model_based controller: non-finite torque at t = {t!r}")
        return ControlOutput(tau, _EMPTY, z1, z2)


_EMPTY = np.zeros(0)
