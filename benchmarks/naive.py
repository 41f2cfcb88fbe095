"""The obvious implementation, kept as the speed baseline.

scipy's ``solve_ivp`` (RK45, rtol 1e-6, atol 1e-8) with a NumPy right-hand side that calls
Pinocchio's ABA and evaluates the RBF network directly (``exp(-||Z - c_j||^2 / eta^2)`` over all
nodes). It is written from the equations, independently of armbound's engine, and reads only the
parameters of a gains file.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from scipy.integrate import solve_ivp


def _a(z, k):
    small = np.abs(z) < 1e-4
    s = np.where(small, 1.0, z)
    return k * np.where(small, z / 2.0, np.log(np.cosh(s)) / np.tanh(s))


def _da(z, k):
    small = np.abs(z) < 1e-4
    s = np.where(small, 1.0, z)
    t = np.tanh(s)
    return k * np.where(small, 0.5, 1.0 - np.log(np.cosh(s)) * (1.0 - t * t) / (t * t))


def naive_rhs_factory(setup):
    """RHS ``f(t, y)`` for the setup's scenario, written out in NumPy."""
    model = setup.plant.model
    data = model.createData()
    c = setup.controller
    g = c.gains
    ref = c.reference
    n = c.n
    kind = c.kind
    if kind != "model_based":
        net = c.network
        centres, eta2 = net.centres, net.eta2
        sel, shift, scale, normalize = net.inputs, net.shift, net.scale, net.normalize
        gamma, vs = net.gamma, net.varsigma
        tanh_law = net.signal == "tanh"
        kf = net.feedback
        ell = centres.shape[0]
    if kind == "output_feedback":
        lam, rho = c.observer.lambda1, c.observer.rho

    def rhs(t, y):
        q, dq = y[:n], y[n : 2 * n]
        a, w, ph, off = ref.amplitude, ref.omega, ref.phase, ref.offset
        qd = a * np.sin(w * t + ph) + off
        dqd = a * w * np.cos(w * t + ph)
        ddqd = -a * w * w * np.sin(w * t + ph)
        z1 = q - qd
        alpha = dqd - _a(z1, g.K)
        if kind == "model_based":
            z2 = dq - alpha
            dalpha = -_da(z1, g.K) * (dq - dqd) + ddqd
            m = pin.crba(model, data, q)
            m = np.triu(m) + np.triu(m, 1).T
            f = (
                pin.computeGeneralizedGravity(model, data, q)
                + pin.computeCoriolisMatrix(model, data, q, dq) @ alpha
                + m @ dalpha
            )
            term = np.clip(f, g.mu_minus, g.mu_plus)
            dxc = np.zeros(0)
        else:
            theta = y[2 * n : 2 * n + n * ell].reshape(n, ell)
            if kind == "output_feedback":
                pi1, pi2 = y[2 * n + n * ell : 3 * n + n * ell], y[3 * n + n * ell :]
                v = pi2 / rho
            else:
                v = dq
            z2 = v - alpha
            zz = (np.concatenate((q, v, z1, z2, qd, dqd))[sel] - shift) / scale
            phi = np.exp(-np.sum((centres - zz) ** 2, axis=1) / eta2)
            if normalize:
                phi = phi / phi.sum()
            psi = theta @ phi
            if kf is not None:  # the feedback inside the bounded term (design = "tracking")
                psi = psi - kf * z2
            b = np.where(psi >= 0, g.mu_plus, g.mu_minus)
            term = b * np.tanh(psi / b)
            dtheta = -gamma[:, None] * (np.outer(np.tanh(z2) if tanh_law else z2, phi) + vs * theta)
            dxc = dtheta.ravel()
            if kind == "output_feedback":
                dxc = np.concatenate((dxc, pi2 / rho, (q - pi1 - lam * pi2) / rho))
        tau = -g.K0 * np.tanh(z1 / g.z1_scale) - g.K1 * np.tanh(z2) + term
        ddq = pin.aba(model, data, q, dq, tau)
        return np.concatenate((dq, ddq, dxc))

    return rhs


def run_naive(setup, duration, t_eval, rtol=1e-6, atol=1e-8):
    """Integrate with solve_ivp; returns (q at t_eval, number of RHS calls).

    Only q is kept (``y`` is cut to the plant's positions as the solver returns it, which still
    stores the full state at t_eval internally: the baseline is the obvious code, not a lean one).
    """
    rhs = naive_rhs_factory(setup)
    y0 = np.concatenate((setup.q0, setup.dq0, setup.controller.initial_state()))
    sol = solve_ivp(rhs, (0.0, duration), y0, method="RK45", rtol=rtol, atol=atol, t_eval=t_eval)
    n = setup.controller.n
    return sol.y[:n].T.copy(), sol.nfev, sol.status
