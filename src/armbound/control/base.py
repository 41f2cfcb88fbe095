"""The bounded backstepping structure shared by the three controllers (paper eq. 16-23).

Errors and virtual control::

    z1 = x1 - x_d,  alpha = -A(z1) + x_d',  z2 = x2 - alpha,  A_i = k_i ln(cosh z1i) / tanh(z1i)

Torque (23), for any ``psi``::

    mu = -K0 tanh(z1 / s0) - K1 tanh(z2) + B tanh(B^-1 psi),   B_i = mu_i^+ if psi_i >= 0 else mu_i^-

so that ``mu_ci^- = -(k0i + k1i + |mu_i^-|) <= mu_i <= k0i + k1i + mu_i^+ = mu_ci^+`` whatever the
state, the reference or the estimate: the bounds follow from the gains alone (Remark 1). The
paper's term is ``tanh(z1)`` (``K0 = 1``, ``s0 = z1_scale = 1`` [rad], the defaults); per joint,
``K0`` and ``z1_scale`` let a sampled loop hold a joint with a rate-limited K1 (docs/method.md,
"The rate rule").

A controller's internal state (network weights, observer) is a flat vector ``xc`` that the
simulator integrates together with the plant; :meth:`Controller.evaluate` is a pure function of
``(t, q, dq, xc)`` returning the torque and ``xc'``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..errors import NonFiniteInput  # noqa: F401 - re-exported
from ..kernels import arrays as _eq
from ..kernels import bundles
from .reference import Reference, kernel_reference


class BoundedGains(NamedTuple):
    """Gains of the bounded structure, one entry per joint.

    Attributes:
        K: ``k_i > 0`` of the virtual control [1/s].
        K1: ``k1_i > 0`` of the ``tanh(z2)`` term [N m] or [N].
        mu_plus: ``mu_i^+ > 0``, budget of the compensation term [N m] or [N].
        mu_minus: ``mu_i^- < 0``, budget of the compensation term [N m] or [N].
        K0: ``k0_i > 0`` of the ``tanh(z1 / s0)`` term [N m] or [N] (the paper's 1).
        z1_scale: ``s0_i > 0``, that term's scale [rad] or [m] (the paper's 1).
    """

    K: np.ndarray
    K1: np.ndarray
    mu_plus: np.ndarray
    mu_minus: np.ndarray
    K0: np.ndarray
    z1_scale: np.ndarray

    @classmethod
    def make(cls, K, K1, mu_plus, mu_minus, K0=None, z1_scale=None) -> BoundedGains:
        """The gains from sequences of one length ``n``; ``K0`` and ``z1_scale`` default to ones."""
        n = np.asarray(K).reshape(-1).shape[0]
        k0 = np.ones(n) if K0 is None else K0
        s0 = np.ones(n) if z1_scale is None else z1_scale
        g = cls(*(np.asarray(v, dtype=float).reshape(-1) for v in (K, K1, mu_plus, mu_minus, k0, s0)))
        for name, v in zip(cls._fields, g):
            if v.shape[0] != n:
                raise ValueError(f"{name} has {v.shape[0]} entries, K has {n}")
            if not np.all(np.isfinite(v)):
                raise ValueError(f"{name} must be finite, got {v.tolist()}")
        if np.any(g.K <= 0):
            raise ValueError(f"K must be > 0, got {g.K.tolist()}")
        if np.any(g.K1 <= 0):
            raise ValueError(f"K1 must be > 0, got {g.K1.tolist()}")
        if np.any(g.K0 <= 0):
            raise ValueError(f"K0 must be > 0, got {g.K0.tolist()}")
        if np.any(g.z1_scale <= 0):
            raise ValueError(f"z1_scale must be > 0, got {g.z1_scale.tolist()}")
        if np.any(g.mu_plus <= 0):
            raise ValueError(f"mu_plus must be > 0, got {g.mu_plus.tolist()}")
        if np.any(g.mu_minus >= 0):
            raise ValueError(f"mu_minus must be < 0, got {g.mu_minus.tolist()}")
        return g

    @property
    def torque_upper(self) -> np.ndarray:
        """``mu_c^+ = k0 + k1 + mu^+`` [N m] or [N]."""
        return torque_bounds(self.K1, self.mu_plus, self.mu_minus, self.K0)[1]

    @property
    def torque_lower(self) -> np.ndarray:
        """``mu_c^- = -(k0 + k1 + |mu^-|)`` [N m] or [N]."""
        return torque_bounds(self.K1, self.mu_plus, self.mu_minus, self.K0)[0]


def torque_bounds(k1, mu_plus, mu_minus, k0=1.0) -> tuple[np.ndarray, np.ndarray]:
    """Remark 1: the torque of eq. (23) and (30) lies in ``[mu_c^-, mu_c^+]`` whatever the state,
    with ``mu_c^+ = k0 + k1 + mu^+`` and ``mu_c^- = -(k0 + k1 + |mu^-|)`` [N m] or [N] (the tanh
    terms are bounded by k0 and k1, the budget term by its budgets; the paper's k0 = 1)."""
    base = np.asarray(k0, dtype=float) + np.asarray(k1, dtype=float)
    return -(base + np.abs(np.asarray(mu_minus, dtype=float))), base + np.asarray(mu_plus, dtype=float)


def budgets_for(k1, lower, upper, k0=1.0) -> tuple[np.ndarray, np.ndarray]:
    """Remark 1 inverted: the budgets ``(mu^+, mu^-)`` whose bounds (:func:`torque_bounds`) are
    ``lower < 0 < upper`` [N m] or [N]: ``mu^+ = upper - k0 - k1``, ``mu^- = lower + k0 + k1``
    (positive and negative only when each bound exceeds k0 + k1 in size)."""
    base = np.asarray(k0, dtype=float) + np.asarray(k1, dtype=float)
    return np.asarray(upper, dtype=float) - base, np.asarray(lower, dtype=float) + base


def budget_term(psi: np.ndarray, mu_plus: np.ndarray, mu_minus: np.ndarray) -> np.ndarray:
    """``B tanh(B^-1 psi)`` with ``B_i = mu_i^+`` for ``psi_i >= 0`` else ``mu_i^-``.

    Lies in ``(mu_i^-, mu_i^+)`` for every finite ``psi`` and is continuous at 0.
    """
    return np.asarray(_eq.budget_term(psi, mu_plus, mu_minus))


def bounded_torque(
    z1: np.ndarray, z2: np.ndarray, k1: np.ndarray, term: np.ndarray, k0=1.0, z1_scale=1.0
) -> np.ndarray:
    """``-K0 tanh(z1 / z1_scale) - K1 tanh(z2) + term``, summed in the order the bounds are
    computed in, so that floating-point rounding (monotone) cannot push it past ``mu_c^+-``."""
    return np.asarray(_eq.bounded_torque(z1, z2, k0, z1_scale, k1, term))


class ControlOutput(NamedTuple):
    """What one evaluation of a controller gives.

    Attributes:
        tau: joint torque ``mu`` [N m] or [N], inside the bounds.
        xc_dot: time derivative of the internal state.
        z1: tracking error [rad] or [m].
        z2: velocity error ``x2 - alpha`` (estimated for output feedback) [rad/s] or [m/s].
    """

    tau: np.ndarray
    xc_dot: np.ndarray
    z1: np.ndarray
    z2: np.ndarray


@dataclass
class Controller(ABC):
    """Common part: gains, reference, bounds and the error variables."""

    gains: BoundedGains
    reference: Reference

    #: whether :meth:`evaluate` reads the measured velocity ``dq``.
    uses_velocity = True
    #: short name used in gains files and results.
    kind = "abstract"

    def __post_init__(self) -> None:
        if self.reference.n != self.n:
            raise ValueError(f"reference has {self.reference.n} joints, the gains {self.n}")

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.gains.K.shape[0]

    @property
    def torque_lower(self) -> np.ndarray:
        """Guaranteed lower torque bound ``mu_c^-`` [N m] or [N]."""
        return self.gains.torque_lower

    @property
    def torque_upper(self) -> np.ndarray:
        """Guaranteed upper torque bound ``mu_c^+`` [N m] or [N]."""
        return self.gains.torque_upper

    @property
    def n_states(self) -> int:
        """Size of the internal state vector ``xc``."""
        return 0

    def initial_state(self) -> np.ndarray:
        """``xc(0)``."""
        return np.zeros(0)

    def kernel_law(self, horizon: float = 600.0):
        """The gains and the reference as the compiled kernels take them (a
        :class:`armbound.kernels.bundles.Law`); a user's own reference (one without
        ``kernel_args``) is tabulated over ``horizon`` [s]."""
        g = self.gains
        return bundles.law(
            g.K, g.K1, g.mu_plus, g.mu_minus, kernel_reference(self.reference, horizon), K0=g.K0, z1_scale=g.z1_scale
        )

    def check_inputs(self, t: float, q: np.ndarray, dq: np.ndarray | None) -> None:
        """Raise :class:`NonFiniteInput` unless ``t``, ``q`` and ``dq`` (if given) are finite: a
        controller never turns a NaN or infinite measurement into a torque."""
        if not (np.isfinite(t) and np.all(np.isfinite(q)) and (dq is None or np.all(np.isfinite(dq)))):
            raise NonFiniteInput(f"{self.kind} controller: non-finite input at t = {t!r}: q = {q}, dq = {dq}")

    def errors(self, t: float, q: np.ndarray, dq: np.ndarray):
        """``(z1, alpha, z2, reference sample)`` at time ``t`` [s]. Raises
        :class:`NonFiniteInput` for a NaN or infinite ``t``, ``q`` or ``dq``."""
        self.check_inputs(t, q, dq)
        ref = self.reference(t)
        z1 = q - ref.q
        alpha = np.asarray(_eq.virtual_control(z1, ref.dq, self.gains.K))
        return z1, alpha, dq - alpha, ref

    @abstractmethod
    def evaluate(self, t: float, q: np.ndarray, dq: np.ndarray | None, xc: np.ndarray) -> ControlOutput:
        """Torque and internal-state derivative at ``(t, q, dq, xc)``.

        ``dq`` is ``None`` for controllers with ``uses_velocity = False``.
        """

    # -- logged summaries (never the full weight history) ---------------------------------
    def theta_norms(self, xc: np.ndarray) -> np.ndarray:
        """``||theta_hat_i||`` per joint; empty for controllers without a network."""
        return np.zeros(0)

    def velocity_estimate(self, xc: np.ndarray) -> np.ndarray | None:
        """Observer velocity estimate, or ``None`` without an observer."""
        return None

    def check_finite(self, t: float, q: np.ndarray, dq: np.ndarray | None, xc: np.ndarray) -> None:
        """Raise :class:`NonFiniteInput` when an input is NaN or infinite."""
        for name, v in (("t", t), ("q", q), ("dq", dq), ("xc", xc)):
            if v is not None and not np.all(np.isfinite(v)):
                raise NonFiniteInput(f"{self.kind} controller: non-finite {name} at t = {t!r}")
