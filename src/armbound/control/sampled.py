"""Sampled-data controllers: what a real-time loop calls at a fixed rate.

``SampledController(controller, dt).step(t, q, dq)`` takes the time [s] and the measured state,
returns the torque to hold over the next ``dt`` [s] (zero-order hold), and advances the internal
state over that period, with the measurements held: the weights exactly for the linear law (32)
and the observer through the exact discretisation of its linear dynamics. Both are stable for any
``dt``. A NaN or infinite input raises :class:`NonFiniteInput`, and no torque is returned.
"""

from __future__ import annotations

import numpy as np

from ..kernels import loop as kern
from .base import Controller, NonFiniteInput
from .neural import has_network, has_observer


class SampledController:
    """A controller run as a sampled-data step at period ``dt`` [s].

    Attributes:
        controller: the continuous-time controller it discretises.
        dt: sampling period [s].
        xc: internal state, updated in place by :meth:`step` (``controller``'s layout).
        z1, z2: the errors of the last step.
    """

    def __init__(self, controller: Controller, dt: float, horizon: float = 600.0):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be > 0, got {dt!r}")
        self.controller = controller
        self.dt = float(dt)
        self.xc = controller.initial_state().copy()
        n = controller.n
        self.n = n
        self.tau = np.empty(n)
        self.z1, self.z2 = np.empty(n), np.empty(n)
        self._nn = has_network(controller)
        self._obs = has_observer(controller)
        if has_network(controller):
            net = controller.network
            assert net is not None  # StateFeedbackNN refuses None
            ell = net.n_nodes
            self._ell = ell
            self._net = net.kernel_net(n)
            # a user's own reference is tabulated over ``horizon`` [s] for the kernel
            self._law = controller.kernel_law(horizon)
            self._theta = self.xc[: n * ell]  # views into xc, updated in place
            self._pi = self.xc[n * ell :].reshape(2, n) if self._obs else None
        if has_observer(controller):
            o = controller.observer
            assert o is not None  # OutputFeedbackNN refuses None
            rho = o.rho_per_joint(n)
            # per joint, the exact ZOH discretisation of the observer's pi' = A pi + B q
            self._ad, self._bd = np.empty((n, 2, 2)), np.empty((n, 2))
            A, B = o.matrices(n)
            from scipy.linalg import expm

            for i in range(n):
                ad = expm(A[i] * self.dt)
                self._ad[i] = ad
                self._bd[i] = np.linalg.solve(A[i], (ad - np.eye(2)) @ B[i])
            self._rho = rho
            self._v = np.empty(n)

    def velocity_estimate(self) -> np.ndarray | None:
        """The controller's velocity estimate now (the observer's; ``None`` if it has none)."""
        return self.controller.velocity_estimate(self.xc)

    def theta_norms(self) -> np.ndarray:
        """``||theta_hat_i||`` per joint now."""
        return self.controller.theta_norms(self.xc)

    def step(self, t: float, q: np.ndarray, dq: np.ndarray | None = None) -> np.ndarray:
        """Torque for ``[t, t + dt)`` from the measured ``q`` (and ``dq`` where used); advances
        the internal state to ``t + dt``. Returns a new array."""
        c = self.controller
        q = np.asarray(q, dtype=float)
        if q.shape != (self.n,):
            raise ValueError(f"{c.kind} step: q must have {self.n} entries, got shape {q.shape}")
        if c.uses_velocity:
            if dq is None:
                raise ValueError(f"{c.kind} step needs the measured velocity dq")
            dq = np.asarray(dq, dtype=float)
            if dq.shape != (self.n,):
                raise ValueError(f"{c.kind} step: dq must have {self.n} entries, got shape {dq.shape}")
        if not self._nn:
            if not (np.isfinite(t) and np.all(np.isfinite(q)) and (dq is None or np.all(np.isfinite(dq)))):
                raise NonFiniteInput(f"{c.kind} step: non-finite input at t = {t!r}: q = {q}, dq = {dq}")
            out = c.evaluate(t, q, dq, self.xc)
            self.z1[:], self.z2[:] = out.z1, out.z2
            return out.tau.copy()
        pi = self._pi  # None without an observer
        if pi is not None:
            v = self._v
            kern.observer_estimates(np.ascontiguousarray(pi[1]), self._rho, v)
        else:
            v = np.ascontiguousarray(dq)
        ok = kern.nn_step(
            float(t), np.ascontiguousarray(q), v, self._theta, self._law, self._net, self.dt, self.tau, self.z1, self.z2
        )
        if not ok:
            raise NonFiniteInput(f"{c.kind} step: non-finite input at t = {t!r}: q = {q}, dq = {dq}")
        if pi is not None:
            pi[:] = np.einsum("ijk,ki->ji", self._ad, pi) + self._bd.T * q
        return self.tau.copy()


class DifferenceVelocity:
    """The velocity a real loop without a velocity sensor computes from its encoders: the
    backward difference of the measured q, through a first-order low-pass filter.

    ::

        d_k = (q_k - q_{k-1}) / dt,   v_k = v_{k-1} + a (d_k - v_{k-1}),   a = dt / (tau + dt)

    (the backward-Euler discretisation of tau v' + v = q'). The first call returns zeros: the
    signal is taken to start at rest (a sampled run differences the tracking error, so there the
    arm is taken to start moving with its reference).

    Attributes:
        dt: the control period [s]; tau: the filter's time constant [s].
    """

    def __init__(self, n: int, dt: float, tau: float):
        if not (dt > 0 and np.isfinite(dt)) or not (tau >= 0 and np.isfinite(tau)):
            raise ValueError(f"dt must be > 0 and tau >= 0, got {dt!r}, {tau!r}")
        self.dt, self.tau = float(dt), float(tau)
        self._a = self.dt / (self.tau + self.dt)
        self._q = None
        self._v = np.zeros(n)

    def update(self, q: np.ndarray) -> np.ndarray:
        """The filtered velocity [rad/s] or [m/s] after measuring ``q`` (a new array)."""
        q = np.asarray(q, dtype=float)
        if self._q is not None:
            self._v = self._v + self._a * ((q - self._q) / self.dt - self._v)
        self._q = q.copy()
        return self._v.copy()
