"""The fast engine: Dormand-Prince 5(4) (the pair of scipy's RK45, with its step-size control
and dense output) stepped in Python, with every operation on the full state compiled.

For the NN controllers one compiled call per stage forms the stage state, evaluates the
controller and writes the derivatives of the weights and the observer; Pinocchio's ABA then
gives q''. Nothing is allocated per stage, and the right-hand side stays a pure function of
(t, y): the controller's internal states are integrated with the plant. The model-based
controller, which needs M, C and G from Pinocchio at every stage, goes through the generic
:class:`armbound.simulation.ClosedLoop` with the same integrator.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
from scipy.integrate import RK45

from . import _kernels as kern
from .controllers import Controller, OutputFeedbackNN, StateFeedbackNN

_C = np.asarray(RK45.C, dtype=float)
_A = np.zeros((7, 7))
_A[: RK45.A.shape[0], : RK45.A.shape[1]] = RK45.A
_A[6, :6] = RK45.B  # stage 7 (FSAL) is evaluated at the new state
_E = np.asarray(RK45.E, dtype=float)
_P = np.asarray(RK45.P, dtype=float)
_SAFETY, _MIN_FACTOR, _MAX_FACTOR = 0.9, 0.2, 10.0


class NNStepper:
    """Compiled stages for :class:`StateFeedbackNN` and :class:`OutputFeedbackNN`."""

    def __init__(self, plant, controller: StateFeedbackNN):
        net = controller.network
        g = controller.gains
        ref = controller.reference
        n, ell = controller.n, net.n_nodes
        self.n, self.ell = n, ell
        self.controller = controller
        self._fd = plant.forward_dynamics
        self.observer = isinstance(controller, OutputFeedbackNN)
        obs = controller.observer if self.observer else None
        grid = net.grid_levels is not None
        levels = np.ascontiguousarray(net._levels if grid else np.zeros((1, 1)))
        centres = np.zeros((1, 1)) if grid else net.centres
        self._params = (
            g.K, g.K1, g.mu_plus, g.mu_minus,
            ref.amplitude, ref.omega, ref.phase, ref.offset,
            levels, centres, np.ascontiguousarray(net._inv_eta2), grid,
        )
        self._law = (net.gamma, float(net.varsigma))
        self._obs = (self.observer, float(obs.lambda1) if obs else 1.0, float(obs.rho) if obs else 1.0)
        d = 4 * n
        # work holds the two half products: m^h + m^(d-h) <= l + 1 entries
        self.zz, self.phi, self.work = np.empty(d), np.empty(ell), np.empty(ell + 1)
        self.tau, self.z1, self.z2, self.v = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        self.norms = np.empty(n)

    def stage(self, t, y, ks, a_row, h, i, ytmp) -> None:
        n = self.n
        obs, lam, rho = self._obs
        kern.nn_stage(t, y, ks, a_row, h, i, n, self.ell, obs, lam, rho, *self._params,
                      *self._law, ytmp, self.zz, self.phi, self.work, self.tau, self.z1, self.z2, self.v)
        ks[i, n : 2 * n] = self._fd(ytmp[:n], ytmp[n : 2 * n], self.tau)

    def outputs(self, t, y):
        """(tau, z1, z2, ||theta_i||, dq_hat or None) at (t, y); copies."""
        n, ell = self.n, self.ell
        obs, _, rho = self._obs
        theta = y[2 * n : 2 * n + n * ell]
        v = y[2 * n + n * ell + n :] / rho if obs else y[n : 2 * n]
        kern.nn_control(t, y[:n], np.ascontiguousarray(v), theta, *self._params, self.zz, self.phi,
                        self.work, self.tau, self.z1, self.z2)
        kern.row_norms(theta, n, ell, self.norms)
        return self.tau.copy(), self.z1.copy(), self.z2.copy(), self.norms.copy(), (v.copy() if obs else None)


class GenericStepper:
    """Stages through :class:`armbound.simulation.ClosedLoop` (any controller)."""

    def __init__(self, loop):
        self.loop = loop
        self.controller: Controller = loop.controller

    def stage(self, t, y, ks, a_row, h, i, ytmp) -> None:
        kern.combine(y, ks, a_row, h, ytmp)
        ks[i] = self.loop(t, ytmp)

    def outputs(self, t, y):
        c = self.controller
        out = self.loop.control(t, y)
        xc = self.loop.split(y)[2]
        return out.tau, out.z1, out.z2, c.theta_norms(xc), c.velocity_estimate(xc)


def make_stepper(loop):
    c = loop.controller
    if isinstance(c, StateFeedbackNN):
        return NNStepper(loop.plant, c)
    return GenericStepper(loop)


class StepFailure(RuntimeError):
    """The integrator cannot continue (non-finite state, step size underflow)."""


def dopri5(stepper, y0: np.ndarray, t_end: float, rtol: float, atol: float, max_step: float,
           t_out: np.ndarray, record: Callable, progress: Callable | None, stats) -> None:
    """Integrate from 0 to ``t_end``; ``record(t, y)`` at each ``t_out`` (sorted, from 0)."""
    size = y0.shape[0]
    ks = np.zeros((7, size))
    y = y0.copy()
    y_new = np.empty(size)
    ytmp = np.empty(size)
    zero = np.zeros(7)
    stepper.stage(0.0, y, ks, zero, 0.0, 0, ytmp)
    stats.nfev += 1
    h = _initial_step(stepper, y, ks, rtol, atol, t_end, ytmp)
    stats.nfev += 1
    t = 0.0
    j = 0
    while j < len(t_out) and t_out[j] <= 0.0:
        record(float(t_out[j]), y)
        j += 1
    rejected = False
    while t < t_end:
        h = min(h, max_step, t_end - t)
        if h < 10 * np.spacing(t):
            raise StepFailure(f"step size underflow at t = {t:.6g} s")
        for i in range(1, 6):
            stepper.stage(t + _C[i] * h, y, ks, _A[i], h, i, ytmp)
        stepper.stage(t + h, y, ks, _A[6], h, 6, y_new)
        stats.nfev += 6
        err = kern.error_norm(y, y_new, ks, _E, h, rtol, atol)
        if not math.isfinite(err):
            if not np.all(np.isfinite(y_new)):
                raise StepFailure(f"non-finite state at t = {t + h:.6g} s")
            err = 1e10
        if err < 1.0:
            factor = _MAX_FACTOR if err == 0.0 else min(_MAX_FACTOR, _SAFETY * err ** -0.2)
            if rejected:
                factor = min(1.0, factor)
            t_new = t + h
            while j < len(t_out) and t_out[j] <= t_new:
                if t_out[j] == t_new:
                    record(float(t_out[j]), y_new)
                else:
                    kern.dense_eval(y, ks, _P, h, (t_out[j] - t) / h, ytmp)
                    record(float(t_out[j]), ytmp)
                j += 1
            stats.steps += 1
            stats.min_step = min(stats.min_step, h)
            stats.max_step = max(stats.max_step, h)
            y, y_new = y_new, y
            ks[0] = ks[6]
            t = t_new
            h *= factor
            rejected = False
            if progress is not None:
                progress(t)
        else:
            h *= max(_MIN_FACTOR, _SAFETY * err ** -0.2)
            rejected = True
            stats.rejected += 1


def _initial_step(stepper, y0, ks, rtol, atol, t_end, ytmp) -> float:
    """Hairer, Norsett & Wanner's starting step (as scipy's select_initial_step, order 5)."""
    f0 = ks[0].copy()
    scale = atol + np.abs(y0) * rtol
    d0 = np.sqrt(np.mean((y0 / scale) ** 2))
    d1 = np.sqrt(np.mean((f0 / scale) ** 2))
    h0 = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
    h0 = min(h0, t_end)
    a_row = np.zeros(7)
    a_row[0] = 1.0
    stepper.stage(h0, y0, ks, a_row, h0, 1, ytmp)  # ks[1] = f(h0, y0 + h0 f0)
    d2 = np.sqrt(np.mean(((ks[1] - f0) / scale) ** 2)) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** 0.2
    return min(100 * h0, h1, t_end)
