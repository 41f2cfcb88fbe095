"""Compiled kernels (numba) for the model-free controllers and the Runge-Kutta engine.

They compute exactly what :mod:`armbound.numerics`, :mod:`armbound.rbf` and
:mod:`armbound.controllers.neural` compute with NumPy (the tests compare the two), in loops that
neither allocate nor leave the CPU cache. No dynamics library is imported here.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_LOG2 = math.log(2.0)
_SERIES = 1e-4  # armbound.numerics.SERIES_THRESHOLD
# Reassociation and contraction only (vectorised sums and FMAs); NaN and inf keep their meaning.
_FM = {"reassoc", "contract"}


@njit(cache=True, inline="always")
def _logcosh(z):
    a = abs(z)
    if a < 1.0:
        s = math.sinh(0.5 * z)
        return math.log1p(2.0 * s * s)
    return a + math.log1p(math.exp(-2.0 * a)) - _LOG2


@njit(cache=True, inline="always")
def _a_over_k(z):
    if abs(z) < _SERIES:
        z2 = z * z
        return z * (0.5 + z2 * (1.0 / 12.0 - z2 / 60.0))
    return _logcosh(z) / math.tanh(z)


@njit(cache=True)
def _kron_into(f, out):
    """Kronecker product of the rows of ``f`` into ``out[:m**d]``; returns its length."""
    d, m = f.shape
    if d == 0:
        out[0] = 1.0
        return 1
    for i in range(m):
        out[i] = f[0, i]
    size = m
    for k in range(1, d):
        # expand in place from the back so that nothing is overwritten before it is read
        for j in range(size - 1, -1, -1):
            v = out[j]
            for i in range(m - 1, -1, -1):
                out[j * m + i] = v * f[k, i]
        size *= m
    return size


@njit(cache=True)
def rbf_phi(zz, levels, centres, inv_eta2, grid, phi, work):
    """phi(Z) into ``phi`` (length l). ``grid``: centres are the tensor grid of ``levels``
    (d x m, itertools.product order) with the single width ``inv_eta2[0]``; else direct sum."""
    ell = phi.shape[0]
    if grid:
        d, m = levels.shape
        inv = inv_eta2[0]
        f = np.empty((d, m))
        for k in range(d):
            for i in range(m):
                e = zz[k] - levels[k, i]
                f[k, i] = math.exp(-e * e * inv)
        # phi = kron(f[0], ..., f[d-1]) = outer(kron of the first half, kron of the second half),
        # so that the final, largest product has long contiguous inner loops.
        h = d // 2
        na = _kron_into(f[:h], work)
        nb = _kron_into(f[h:], work[na:])
        b = work[na : na + nb]
        for j in range(na):
            v = work[j]
            base = j * nb
            for i in range(nb):
                phi[base + i] = v * b[i]
    else:
        d = centres.shape[1]
        for j in range(ell):
            s = 0.0
            for k in range(d):
                e = zz[k] - centres[j, k]
                s += e * e
            phi[j] = math.exp(-s * inv_eta2[j])


@njit(cache=True, fastmath=_FM)
def nn_control(t, q, v, theta, K, K1, mup, mum, amp, omega, phase, offset,
               levels, centres, inv_eta2, grid, zz, phi, work, tau, z1, z2):
    """Torque of eq. (30) (v = measured q') or (43) (v = observer estimate) into ``tau``;
    z1, z2 and phi(Z) are left in their buffers for the adaptation law."""
    n = q.shape[0]
    ell = phi.shape[0]
    for i in range(n):
        arg = omega[i] * t + phase[i]
        qd = amp[i] * math.sin(arg) + offset[i]
        dqd = amp[i] * omega[i] * math.cos(arg)
        e1 = q[i] - qd
        alpha = dqd - K[i] * _a_over_k(e1)
        z1[i] = e1
        z2[i] = v[i] - alpha
        zz[i] = q[i]
        zz[n + i] = v[i]
        zz[2 * n + i] = e1
        zz[3 * n + i] = z2[i]
    rbf_phi(zz, levels, centres, inv_eta2, grid, phi, work)
    for i in range(n):
        psi = 0.0
        for j in range(ell):
            psi += theta[i * ell + j] * phi[j]
        b = mup[i] if psi >= 0.0 else mum[i]
        tau[i] = (-math.tanh(z1[i]) - K1[i] * math.tanh(z2[i])) + b * math.tanh(psi / b)


@njit(cache=True, fastmath=_FM)
def nn_stage(t, y, ks, a_row, h, stage, n, ell, observer, lam, rho,
             K, K1, mup, mum, amp, omega, phase, offset, levels, centres, inv_eta2, grid,
             gamma, varsigma, ytmp, zz, phi, work, tau, z1, z2, v):
    """One Runge-Kutta stage of the closed loop with an NN controller.

    ``ytmp = y + h * sum_j a_row[j] ks[j]``; then writes ``ks[stage]`` with q' and the internal
    states' derivatives (weights, observer) and ``tau``; the caller fills q'' = ABA(q, q', tau)
    into ``ks[stage, n:2n]``.
    """
    combine(y, ks, a_row, h, ytmp)
    off = 2 * n
    obs = off + n * ell
    if observer:
        for i in range(n):
            v[i] = ytmp[obs + n + i] / rho
    else:
        for i in range(n):
            v[i] = ytmp[n + i]
    nn_control(t, ytmp[:n], v, ytmp[off:obs], K, K1, mup, mum, amp, omega, phase, offset,
               levels, centres, inv_eta2, grid, zz, phi, work, tau, z1, z2)
    k = ks[stage]
    for i in range(n):
        k[i] = ytmp[n + i]
        g = gamma[i]
        zi = z2[i]
        base = off + i * ell
        for j in range(ell):
            k[base + j] = -g * (phi[j] * zi + varsigma * ytmp[base + j])
    if observer:
        inv = 1.0 / rho
        for i in range(n):
            p1 = ytmp[obs + i]
            p2 = ytmp[obs + n + i]
            k[obs + i] = p2 * inv
            k[obs + n + i] = (ytmp[i] - p1 - lam * p2) * inv


@njit(cache=True, fastmath=_FM)
def combine(y, ks, a_row, h, out):
    """out = y + h * sum_j a_row[j] ks[j] (7 rows; zero coefficients cost a multiply)."""
    a0, a1, a2, a3, a4, a5, a6 = a_row[0], a_row[1], a_row[2], a_row[3], a_row[4], a_row[5], a_row[6]
    k0, k1, k2, k3, k4, k5, k6 = ks[0], ks[1], ks[2], ks[3], ks[4], ks[5], ks[6]
    for p in range(y.shape[0]):
        out[p] = y[p] + h * (a0 * k0[p] + a1 * k1[p] + a2 * k2[p] + a3 * k3[p] + a4 * k4[p]
                             + a5 * k5[p] + a6 * k6[p])


@njit(cache=True, fastmath=_FM)
def error_norm(y, y_new, ks, e, h, rtol, atol):
    """RMS of ``h * sum_j e_j ks[j]`` scaled by ``atol + rtol * max(|y|, |y_new|)``."""
    e0, e1, e2, e3, e4, e5, e6 = e[0], e[1], e[2], e[3], e[4], e[5], e[6]
    k0, k1, k2, k3, k4, k5, k6 = ks[0], ks[1], ks[2], ks[3], ks[4], ks[5], ks[6]
    s = 0.0
    for p in range(y.shape[0]):
        acc = e0 * k0[p] + e1 * k1[p] + e2 * k2[p] + e3 * k3[p] + e4 * k4[p] + e5 * k5[p] + e6 * k6[p]
        r = h * acc / (atol + rtol * max(abs(y[p]), abs(y_new[p])))
        s += r * r
    return math.sqrt(s / y.shape[0])


@njit(cache=True)
def dense_eval(y_old, ks, pmat, h, x, out):
    """Dormand-Prince dense output at ``t_old + x h``: ``y_old + h ks^T P [x, x^2, x^3, x^4]``."""
    nst = pmat.shape[0]
    w = np.empty(nst)
    for j in range(nst):
        w[j] = x * (pmat[j, 0] + x * (pmat[j, 1] + x * (pmat[j, 2] + x * pmat[j, 3])))
    combine(y_old, ks, w, h, out)


@njit(cache=True)
def row_norms(theta, n, ell, out):
    for i in range(n):
        s = 0.0
        for j in range(ell):
            x = theta[i * ell + j]
            s += x * x
        out[i] = math.sqrt(s)


@njit(cache=True)
def nn_step(t, q, v, theta, K, K1, mup, mum, amp, omega, phase, offset,
            levels, centres, inv_eta2, grid, gamma, varsigma, dt,
            zz, phi, work, tau, z1, z2):
    """Sampled-data step: torque at (t, q, v) into ``tau``, then the weights advanced over ``dt``
    with phi and z2 held (exact for the linear law (32) under zero-order hold)."""
    n = q.shape[0]
    ell = phi.shape[0]
    nn_control(t, q, v, theta, K, K1, mup, mum, amp, omega, phase, offset,
               levels, centres, inv_eta2, grid, zz, phi, work, tau, z1, z2)
    for i in range(n):
        gs = gamma[i] * varsigma * dt
        if gs > 1e-12:
            decay = math.exp(-gs)
            gain = gamma[i] * (-math.expm1(-gs)) / (gamma[i] * varsigma)
        else:
            decay = 1.0 - gs
            gain = gamma[i] * dt * (1.0 - 0.5 * gs)
        zi = z2[i]
        base = i * ell
        for j in range(ell):
            theta[base + j] = decay * theta[base + j] - gain * phi[j] * zi
