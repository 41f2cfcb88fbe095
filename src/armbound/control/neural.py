"""Adaptive neural bounded control, model-free.

State feedback, eq. (30)-(33)::

    Z = [x1, x2, z1, z2],  psi_hat_i = theta_hat_i^T phi(Z)
    mu = -K0 tanh(z1 / s0) - K1 tanh(z2) + B tanh(B^-1 (psi_hat - k_f z2))
    theta_hat_i' = -gamma_i (phi(Z) z2_i + varsigma theta_hat_i)

``k_f`` (the network's ``feedback``, 0 in the paper) is a proportional feedback inside the same
bounded term (docs/learning.md): it holds the path while the weights learn, and it is not stored.

Output feedback, eq. (41)-(46): the same with ``x2`` replaced by the high-gain observer's
``x2_hat`` (so ``z2_hat = x2_hat - alpha`` and ``Z_hat = [x1, x2_hat, z1, z2_hat]``).

``delta_i`` of (33) is taken as the sign of ``psi_hat_i`` (``l_i = 0``): the only usable rule, and
the one that keeps the term continuous. Neither controller sees M, C or G: this module does not
import any dynamics library.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeGuard

import numpy as np

from ..kernels import bundles
from .base import Controller, ControlOutput, NonFiniteInput, bounded_torque, budget_term
from .observer import HighGainObserver
from .rbf import RBFNetwork
from .reference import kernel_reference


@dataclass
class StateFeedbackNN(Controller):
    """Eq. (30)-(33). Internal state: ``theta_hat`` flattened, ``n * l`` values."""

    network: RBFNetwork | None = None
    #: ``theta_hat(0)``: one value for every weight, or the ``(n, l)`` weights (a stored network).
    theta0: float | np.ndarray = 0.0
    kind = "state_feedback"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.network is None:
            raise ValueError(f"the {self.kind} controller needs a network")
        if self.network.n_outputs != self.n:
            raise ValueError(f"network has {self.network.n_outputs} outputs, the gains {self.n} joints")
        if self.network.z_dim not in (4 * self.n, 6 * self.n):
            raise ValueError(
                f"network reads a Z of {self.network.z_dim} entries; Z has {4 * self.n} "
                f"([q, q', z1, z2]) or {6 * self.n} (with [q_d, q_d'])"
            )
        self._n_theta = self.n * self.network.n_nodes
        th = np.asarray(self.theta0, dtype=float)
        if th.ndim and th.shape != (self.n, self.network.n_nodes):
            raise ValueError(
                f"theta0 must be a number or ({self.n}, {self.network.n_nodes}) weights, got shape {th.shape}"
            )
        if not np.all(np.isfinite(th)):
            raise ValueError("theta0 must be finite")

    @property
    def n_states(self) -> int:
        """The internal state's size: the ``n * l`` weights."""
        return self._n_theta

    def initial_weights(self) -> np.ndarray:
        """``theta_hat(0)`` flattened (``n * l`` values, a new array)."""
        assert self.network is not None  # __post_init__ refuses None
        return np.broadcast_to(np.asarray(self.theta0, dtype=float), (self.n, self.network.n_nodes)).reshape(-1).copy()

    def initial_state(self) -> np.ndarray:
        """The internal state at t = 0: :meth:`initial_weights`."""
        return self.initial_weights()

    def theta(self, xc: np.ndarray) -> np.ndarray:
        """``theta_hat`` as ``(n, l)`` (a view into ``xc``)."""
        assert self.network is not None  # __post_init__ refuses None
        return xc[: self._n_theta].reshape(self.n, self.network.n_nodes)

    def theta_norms(self, xc: np.ndarray) -> np.ndarray:
        """``||theta_hat_i||`` per joint, from the internal state ``xc``."""
        return np.linalg.norm(self.theta(xc), axis=1)

    def kernel_law(self, horizon: float = 600.0):
        """The compiled kernels' law bundle (:func:`armbound.kernels.bundles.law`) with the network's
        gamma, varsigma, signal and feedback; the reference tabulated over ``horizon`` [s]."""
        net = self.network
        assert net is not None  # __post_init__ refuses None
        g = self.gains
        ref = kernel_reference(self.reference, horizon)
        return bundles.law(
            g.K,
            g.K1,
            g.mu_plus,
            g.mu_minus,
            ref,
            net.gamma,
            net.varsigma,
            net.signal == "tanh",
            K0=g.K0,
            z1_scale=g.z1_scale,
            feedback=net.feedback,
        )

    def _law(self, t, q, v, xc):
        """Torque and ``theta'`` for velocity (measured or estimated) ``v``."""
        z1, alpha, z2, ref = self.errors(t, q, v)
        net = self.network
        phi = net.phi(np.concatenate((q, v, z1, z2, ref.q, ref.dq))[: net.z_dim])
        theta = self.theta(xc)
        psi = theta @ phi
        if net.feedback is not None:  # the feedback inside the bounded term
            psi = psi - net.feedback * z2
        g = self.gains
        tau = bounded_torque(z1, z2, g.K1, budget_term(psi, g.mu_plus, g.mu_minus), g.K0, g.z1_scale)
        if not np.all(np.isfinite(tau)):
            raise NonFiniteInput(f"{self.kind} controller: non-finite torque at t = {t!r}")
        return tau, net.theta_dot(theta, phi, z2).reshape(-1), z1, z2

    def evaluate(self, t, q, dq, xc) -> ControlOutput:
        """Eq. (30)-(32) at ``t`` [s] with the measured velocity ``dq``: the torque and ``theta_hat'``."""
        tau, dtheta, z1, z2 = self._law(t, q, dq, xc)
        return ControlOutput(tau, dtheta, z1, z2)


@dataclass
class OutputFeedbackNN(StateFeedbackNN):
    """Eq. (41)-(46). Internal state: ``[theta_hat (n*l), pi1 (n), pi2 (n)]``."""

    observer: HighGainObserver | None = None
    pi0: tuple[np.ndarray, np.ndarray] | None = None
    uses_velocity = False
    kind = "output_feedback"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.observer is None:
            raise ValueError("the output_feedback controller needs an observer")

    @property
    def n_states(self) -> int:
        """The internal state's size: the ``n * l`` weights and the observer's ``2 n``."""
        return self._n_theta + 2 * self.n

    def initial_state(self) -> np.ndarray:
        """The internal state at t = 0: the weights, then ``pi1``, ``pi2`` (zeros without ``pi0``)."""
        pi1, pi2 = self.pi0 if self.pi0 is not None else (np.zeros(self.n), np.zeros(self.n))
        return np.concatenate((self.initial_weights(), pi1, pi2))

    def observer_state(self, xc):
        """``(pi1, pi2)`` (views into ``xc``)."""
        n, k = self.n, self._n_theta
        return xc[k : k + n], xc[k + n : k + 2 * n]

    def velocity_estimate(self, xc: np.ndarray) -> np.ndarray:
        """The observer's estimate of ``q'`` from the internal state ``xc``."""
        assert self.observer is not None  # __post_init__ refuses None
        return self.observer.estimate(self.observer_state(xc)[1])

    def evaluate(self, t, q, dq, xc) -> ControlOutput:
        """Eq. (41)-(46) at ``t`` [s]: the law on the observer's velocity estimate (``dq`` is not
        read), with ``theta_hat'`` and the observer's ``pi'``."""
        obs = self.observer
        assert obs is not None  # __post_init__ refuses None
        pi1, pi2 = self.observer_state(xc)
        v_hat = obs.estimate(pi2)
        tau, dtheta, z1, z2 = self._law(t, q, v_hat, xc)
        dpi1, dpi2 = obs.derivative(pi1, pi2, q)
        return ControlOutput(tau, np.concatenate((dtheta, dpi1, dpi2)), z1, z2)


def has_network(c: Controller) -> TypeGuard[StateFeedbackNN]:
    """Whether ``c`` learns with an RBF network: it has ``network``, weights in its internal
    state (``theta``) and a compiled law (the adaptive NN controllers, eq. 30-33 and 41-46). What
    the engines, the results and the studies ask of a controller, rather than its class."""
    return getattr(c, "network", None) is not None and callable(getattr(c, "theta", None))


def has_observer(c: Controller) -> TypeGuard[OutputFeedbackNN]:
    """Whether ``c`` estimates the velocity with a high-gain observer whose state follows the
    weights in its internal state (``observer``, ``observer_state``; eq. 41-46)."""
    return has_network(c) and getattr(c, "observer", None) is not None and callable(getattr(c, "observer_state", None))
