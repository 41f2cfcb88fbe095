"""Model-based bounded control, paper eq. (23)-(25): the with-model reference.

``f = G(q) + C(q, q') alpha + M(q) alpha'`` with
``alpha' = -diag(dA/dz1) (x2 - x_d') + x_d''`` (the errors by a compiled kernel, the same
functions as :mod:`armbound.control.numerics`; the tests compare them). The paper writes the compensation as
``B tanh(B^-1 psi)`` with ``psi_i = B_i arctanh(f_i / B_i)``, which equals ``f_i`` while
``mu_i^- < f_i < mu_i^+`` and is undefined beyond; it is computed here as ``f`` clipped into
``[mu_i^-, mu_i^+]``: identical where the paper's expression is defined, saturating where the model
asks for more than the budget.

The model is given through :class:`RigidBodyDynamics`; this module does not know where it comes
from (the Pinocchio plant implements it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..kernels.loop import backstep_errors
from .base import Controller, ControlOutput, NonFiniteInput, bounded_torque
from .reference import kernel_reference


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
        self._ref = (self.gains.K, *kernel_reference(self.reference, 600.0))

    def compensation(self, t: float, q: np.ndarray, dq: np.ndarray):
        """``(z1, z2, f)`` with the model term ``f = G + C alpha + M alpha'`` [N m] or [N]."""
        n = self.n
        z1, z2, alpha, dalpha = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        backstep_errors(
            float(t),
            np.ascontiguousarray(q, dtype=float),
            np.ascontiguousarray(dq, dtype=float),
            *self._ref,
            z1,
            z2,
            alpha,
            dalpha,
        )
        m = self.model
        assert m is not None  # __post_init__ refuses None
        f = m.gravity(q) + m.coriolis_matrix(q, dq) @ alpha + m.mass_matrix(q) @ dalpha
        return z1, z2, f

    def evaluate(self, t, q, dq, xc) -> ControlOutput:
        self.check_inputs(t, q, dq)
        z1, z2, f = self.compensation(t, q, dq)
        term = np.clip(f, self.gains.mu_minus, self.gains.mu_plus)
        tau = bounded_torque(z1, z2, self.gains.K1, term)
        if not np.all(np.isfinite(tau)):
            raise NonFiniteInput(f"model_based controller: non-finite torque at t = {t!r}")
        return ControlOutput(tau, _EMPTY, z1, z2)


_EMPTY = np.zeros(0)
