"""Compiled loops (numba) of the model-free controllers, the fast engine and the sampled step.

Every equation they evaluate is a call into :mod:`.equations`; what is here is the loops around
them: the errors and Z over the joints, the network's activations, the torque, the sampled-data
update, and the Dormand-Prince stages with the weights in coefficient form. The kernels take
their constants and buffers bundled (:mod:`.bundles`). No dynamics library is imported here.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .equations import (
    bounded_torque,
    law_hold,
    law_rate,
    law_signal,
    model_term,
    nn_torque,
    observer_estimate,
    observer_rate,
    quintic,
    segment,
    sinusoid,
    virtual_control,
    virtual_control_rate,
)

# Reassociation and contraction only (vectorised sums and FMAs); NaN and inf keep their meaning.
_FM = {"reassoc", "contract"}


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


# --- the reference and the errors (eq. 16-18) ------------------------------------------------


@njit(cache=True, inline="always")
def ref_segment(law, t):
    """``(segment, u, hold)`` of the law's reference at ``t`` [s] (the sinusoid: no segments)."""
    if law.knots.shape[0] == 0:
        return 0, 0.0, False
    return segment(t, law.knots, law.cycle)


@njit(cache=True, inline="always")
def ref_at(law, t, i, seg, u, hold):
    """``(q_d, q_d', q_d'')`` of joint ``i`` at ``t`` [s]: the sinusoid, or segment ``seg`` of the
    piecewise quintic at local time ``u`` (from :func:`ref_segment`)."""
    if law.knots.shape[0] == 0:
        return sinusoid(law.amplitude[i], law.omega[i], law.phase[i], law.offset[i], t)
    return quintic(law.coeffs[seg, i], u, hold)


@njit(cache=True)
def reference_table(ts, amplitude, omega, phase, offset, knots, coeffs, cycle, Q, DQ, DDQ):
    """``(q_d, q_d', q_d'')`` at each time of ``ts`` [s] into rows of ``Q``, ``DQ``, ``DDQ``: the
    sinusoid when ``knots`` is empty, else the piecewise quintic (what the NumPy-facing references
    evaluate)."""
    n = Q.shape[1]
    for r in range(ts.shape[0]):
        t = ts[r]
        if knots.shape[0] == 0:
            for i in range(n):
                Q[r, i], DQ[r, i], DDQ[r, i] = sinusoid(amplitude[i], omega[i], phase[i], offset[i], t)
        else:
            seg, u, hold = segment(t, knots, cycle)
            for i in range(n):
                Q[r, i], DQ[r, i], DDQ[r, i] = quintic(coeffs[seg, i], u, hold)


@njit(cache=True, inline="always")
def _joint_errors(i, n, qi, vi, qd, dqd, k, zz, z1, z2):
    """Joint ``i``'s z1 = q - q_d, z2 = v - alpha (eq. 16-18) and its entries of
    Z = [q, v, z1, z2, q_d, q_d'] (``v``: the measured or the estimated velocity)."""
    e1 = qi - qd
    z1[i] = e1
    z2[i] = vi - virtual_control(e1, dqd, k)
    zz[i] = qi
    zz[n + i] = vi
    zz[2 * n + i] = e1
    zz[3 * n + i] = z2[i]
    zz[4 * n + i] = qd
    zz[5 * n + i] = dqd


@njit(cache=True, inline="always")
def errors_and_z(t, q, v, law, zz, z1, z2):
    """z1, z2 and Z into the buffers for the law's reference at ``t`` [s]."""
    n = q.shape[0]
    seg, u, hold = ref_segment(law, t)
    for i in range(n):
        qd, dqd, _ = ref_at(law, t, i, seg, u, hold)
        _joint_errors(i, n, q[i], v[i], qd, dqd, law.K[i], zz, z1, z2)


@njit(cache=True, inline="always")
def _joint_backstep(i, qi, dqi, qd, dqd, ddqd, k, z1, z2, alpha, dalpha):
    """Joint ``i``'s z1, alpha, z2 and alpha' (eq. 16-18) into the buffers."""
    e1 = qi - qd
    z1[i] = e1
    alpha[i] = virtual_control(e1, dqd, k)
    z2[i] = dqi - alpha[i]
    dalpha[i] = virtual_control_rate(e1, dqi, dqd, ddqd, k)


@njit(cache=True)
def backstep_errors(q, dq, qd, dqd, ddqd, K, z1, z2, alpha, dalpha):
    """z1, z2, alpha and alpha' (eq. 16-18) for a reference sample ``(qd, dqd, ddqd)``."""
    for i in range(q.shape[0]):
        _joint_backstep(i, q[i], dq[i], qd[i], dqd[i], ddqd[i], K[i], z1, z2, alpha, dalpha)


# --- the network's activations -----------------------------------------------------------------


@njit(cache=True)
def rbf_phi(zz, net, phi, f):
    """phi at the network's inputs ``zs[k] = (zz[inputs[k]] - shift[k]) inv_scale[k]`` (``zz``:
    Z, usually ``net.zz``) into ``phi`` (length l): ``phi_j = exp(-||zs - c_j||^2 / eta_j^2)``, divided by
    its sum when ``net.normalize``. On a grid (centres the tensor grid of ``levels``, d x m, in
    itertools.product order, one width) phi is the Kronecker product of the d x m
    one-dimensional factors, which are left in ``f``; else the direct sum (``f`` unused)."""
    sel, shift, inv_scale, zs = net.inputs, net.shift, net.inv_scale, net.zs
    inv_eta2, work = net.inv_eta2, net.work
    for k in range(sel.shape[0]):
        zs[k] = (zz[sel[k]] - shift[k]) * inv_scale[k]
    ell = phi.shape[0]
    tiny = 1e-300
    if net.grid:
        levels = net.levels
        d, m = levels.shape
        inv = inv_eta2[0]
        for k in range(d):
            for i in range(m):
                e = zs[k] - levels[k, i]
                f[k, i] = math.exp(-e * e * inv)
        if net.normalize:
            # sum_j phi_j = prod_k sum_i f[k, i]: scaling the first factor normalises phi (and
            # keeps the Kronecker structure the Gram products rely on)
            total = 1.0
            for k in range(d):
                rs = 0.0
                for i in range(m):
                    rs += f[k, i]
                total *= rs
            inv = 1.0 / max(total, tiny)
            for i in range(m):
                f[0, i] *= inv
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
        centres = net.centres
        d = centres.shape[1]
        for j in range(ell):
            s = 0.0
            for k in range(d):
                e = zs[k] - centres[j, k]
                s += e * e
            phi[j] = math.exp(-s * inv_eta2[j])
        if net.normalize:
            total = 0.0
            for j in range(ell):
                total += phi[j]
            inv = 1.0 / max(total, tiny)
            for j in range(ell):
                phi[j] *= inv


@njit(cache=True, fastmath=_FM)
def _dot(a, b):
    s = 0.0
    for j in range(a.shape[0]):
        s += a[j] * b[j]
    return s


# --- the NN controllers, eq. (30)-(33) and (41)-(46) -------------------------------------------


@njit(cache=True, fastmath=_FM, inline="always")
def _nn_torque(theta, law, net, tau, z1, z2):
    """psi_i = theta_i . phi (phi in ``net.phi``) and the torque of eq. (30) into ``tau``."""
    phi = net.phi
    ell = phi.shape[0]
    for i in range(tau.shape[0]):
        psi = _dot(theta[i * ell : (i + 1) * ell], phi)
        tau[i] = nn_torque(
            z1[i], z2[i], law.K0[i], law.Z1S[i], law.K1[i], law.mu_plus[i], law.mu_minus[i], psi, law.feedback[i]
        )


@njit(cache=True, fastmath=_FM)
def nn_control(t, q, v, theta, law, net, tau, z1, z2):
    """Torque of eq. (30) (v = measured q') or (43) (v = observer estimate) at ``t`` [s] for the
    law's reference into ``tau``; z1, z2 and phi(Z) (``net.phi``) are left for the adaptation law."""
    errors_and_z(t, q, v, law, net.zz, z1, z2)
    rbf_phi(net.zz, net, net.phi, net.factors)
    _nn_torque(theta, law, net, tau, z1, z2)


@njit(cache=True)
def nn_step(t, q, v, theta, law, net, dt, tau, z1, z2):
    """Sampled-data step: torque at (t, q, v) into ``tau``, then the weights advanced over ``dt``
    [s] with phi and the law's signal held (exact for the linear law (32) under zero-order hold).
    Returns False, touching nothing, when t, q or v is not finite."""
    n = q.shape[0]
    if not math.isfinite(t):
        return False
    for i in range(n):
        if not (math.isfinite(q[i]) and math.isfinite(v[i])):
            return False
    nn_control(t, q, v, theta, law, net, tau, z1, z2)
    phi = net.phi
    ell = phi.shape[0]
    for i in range(n):
        decay, gain = law_hold(law.gamma[i], law.varsigma, dt)
        s = law_signal(z2[i], law.tanh_law)
        base = i * ell
        for j in range(ell):
            theta[base + j] = decay * theta[base + j] - gain * phi[j] * s
    return True


@njit(cache=True, fastmath=_FM)
def observer_rates(pi1, pi2, x1, lambda1, rho, d1, d2):
    """``(pi1', pi2')`` of the high-gain observer (eq. 41) per joint into ``d1``, ``d2``."""
    for i in range(x1.shape[0]):
        d1[i], d2[i] = observer_rate(pi1[i], pi2[i], x1[i], lambda1, rho[i])


@njit(cache=True, fastmath=_FM)
def observer_estimates(pi2, rho, out):
    """``x2_hat = pi2 / rho`` (eq. 42) per joint into ``out``."""
    for i in range(pi2.shape[0]):
        out[i] = observer_estimate(pi2[i], rho[i])


# --- the model-based controller, eq. (23) ------------------------------------------------------


@njit(cache=True, fastmath=_FM, inline="always")
def _model_torque(alpha, dalpha, Mq, Cq, Gq, law, tau, z1, z2):
    """Eq. (23) from alpha and alpha': the term ``f = G + C alpha + M alpha'`` through
    :func:`model_term`, plus ``-K0 tanh z1 - K1 tanh z2``, into ``tau``. Returns False when the
    torque is not finite."""
    n = alpha.shape[0]
    ok = True
    for i in range(n):
        f = Gq[i]
        for j in range(n):
            f += Cq[i, j] * alpha[j] + Mq[i, j] * dalpha[j]
        tau[i] = bounded_torque(
            z1[i], z2[i], law.K0[i], law.Z1S[i], law.K1[i], model_term(f, law.mu_plus[i], law.mu_minus[i])
        )
        ok = ok and math.isfinite(tau[i])
    return ok


@njit(cache=True, fastmath=_FM)
def mb_torque_at(q, dq, qd, dqd, ddqd, Mq, Cq, Gq, law, tau, z1, z2):
    """Eq. (23) for a reference sample, with the model's M(q), C(q, q') and G(q), into ``tau``;
    z1, z2 into their buffers. Returns False when the torque is not finite."""
    n = q.shape[0]
    alpha, dalpha = np.empty(n), np.empty(n)
    backstep_errors(q, dq, qd, dqd, ddqd, law.K, z1, z2, alpha, dalpha)
    return _model_torque(alpha, dalpha, Mq, Cq, Gq, law, tau, z1, z2)


@njit(cache=True, fastmath=_FM)
def mb_torque(t, q, dq, Mq, Cq, Gq, law, tau, z1, z2):
    """:func:`mb_torque_at` for the law's reference at ``t`` [s]. Returns False, with ``tau``
    not finite, when an input or the torque is not finite."""
    n = q.shape[0]
    if not math.isfinite(t):
        return False
    for i in range(n):
        if not (math.isfinite(q[i]) and math.isfinite(dq[i])):
            return False
    alpha, dalpha = np.empty(n), np.empty(n)
    seg, u, hold = ref_segment(law, t)
    for i in range(n):
        qd, dqd, ddqd = ref_at(law, t, i, seg, u, hold)
        _joint_backstep(i, q[i], dq[i], qd, dqd, ddqd, law.K[i], z1, z2, alpha, dalpha)
    return _model_torque(alpha, dalpha, Mq, Cq, Gq, law, tau, z1, z2)


@njit(cache=True, fastmath=_FM)
def _gram(fa, fb):
    """phi_a . phi_b for Kronecker-structured activations: the product of the factor dots."""
    g = 1.0
    for k in range(fa.shape[0]):
        s = 0.0
        for i in range(fa.shape[1]):
            s += fa[k, i] * fb[k, i]
        g *= s
    return g


@njit(cache=True, fastmath=_FM)
def combine(y, ks, a_row, h, out):
    """out = y + h * sum_j a_row[j] ks[j] (7 rows; zero coefficients cost a multiply)."""
    a0, a1, a2, a3, a4, a5, a6 = a_row[0], a_row[1], a_row[2], a_row[3], a_row[4], a_row[5], a_row[6]
    k0, k1, k2, k3, k4, k5, k6 = ks[0], ks[1], ks[2], ks[3], ks[4], ks[5], ks[6]
    for p in range(y.shape[0]):
        out[p] = y[p] + h * (a0 * k0[p] + a1 * k1[p] + a2 * k2[p] + a3 * k3[p] + a4 * k4[p] + a5 * k5[p] + a6 * k6[p])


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


# --- Dormand-Prince on the closed loop with the weights kept in coefficient form ------------
#
# The weights obey the linear law theta_i' = -gamma_i (s_i phi + varsigma theta_i), so every
# Runge-Kutta stage value of theta_i lies in span{theta_n,i, phi_0, ..., phi_6}, where phi_k is
# the activation vector at stage k:  theta_s,i = C[s, i] theta_n,i + sum_k D[s, k, i] phi_k.
# The stage estimate psi_s,i = theta_s,i . phi_s then needs only U[s, i] = theta_n,i . phi_s and
# the Gram matrix G[k, s] = phi_k . phi_s, and theta is formed once per accepted step. This is
# the same Dormand-Prince method on the full state, in O(l) work per stage instead of O(n l).
# The kernels take the stepper's state as one bundle, ``w`` (bundles.Dopri); they are named dopri_*,
# as the implicit engine's are ros_* (kernels/rosenbrock.py).


@njit(cache=True, fastmath=_FM, inline="always")
def _combination(a, h, i, CC, D, S, gamma, varsigma, dk):
    """``h sum_j a_j theta'_j`` of joint ``i`` (eq. 32 at the stage values) in coefficients: the
    coefficient on theta_n is returned, those on phi_k go into ``dk``. Every combination of the
    stages (a stage value, the error estimate, the dense output) is this one recursion."""
    csum = 0.0
    for j in range(7):
        if a[j] != 0.0:
            csum += a[j] * CC[j, i]
    for k in range(7):
        dsum = 0.0
        for j in range(7):
            if a[j] != 0.0:
                dsum += a[j] * D[j, k, i]
        dk[k] = h * law_rate(dsum, a[k], S[k, i], gamma, varsigma)
    return h * law_rate(csum, 0.0, 0.0, gamma, varsigma)


@njit(cache=True, fastmath=_FM, inline="always")
def _velocity(w, yf, v):
    """The velocity the controller uses at fast state ``yf``: measured, or the observer's."""
    n = w.n
    for i in range(n):
        v[i] = observer_estimate(yf[3 * n + i], w.rho[i]) if w.observer else yf[n + i]


@njit(cache=True, fastmath=_FM)
def dopri_stage(s, t, h, arow, yf, w):
    """Stage ``s`` at time ``t`` [s]: the fast state ``yf = yf_n + h sum_j arow[j] KF[j]`` (q, q'
    and the observer), phi_s, U[s], G[:s+1, s], the coefficients C[s], D[s], the law's signal
    S[s] and the torque (into ``w.tau``); writes KF[s] except the q'' entries, which the caller
    fills from the plant. For grid layouts ``FS[s]`` keeps phi_s's factors, and the Gram entries
    are products of factor dots (O(d m) instead of O(l))."""
    n, law, net = w.n, w.law, w.net
    yf0, KF, S, CC, D, G, U, PHI, FS, TH = w.yf, w.KF, w.S, w.CC, w.D, w.G, w.U, w.PHI, w.FS, w.TH
    z1, tau, dk = w.z1, w.tau, w.dk
    m = yf0.shape[0]
    for p in range(m):
        acc = 0.0
        for j in range(7):
            c = arow[j]
            if c != 0.0:
                acc += c * KF[j, p]
        yf[p] = yf0[p] + h * acc
    _velocity(w, yf, w.v)
    errors_and_z(t, yf[:n], w.v, law, net.zz, z1, S[s])  # S[s] holds z2 until the torque is known
    phi = PHI[s]
    rbf_phi(net.zz, net, phi, FS[s])
    grid = net.grid
    for k in range(s + 1):
        G[k, s] = _gram(FS[k], FS[s]) if grid else _dot(PHI[k], phi)
        G[s, k] = G[k, s]
    for i in range(n):
        U[s, i] = _dot(TH[i], phi)
    for i in range(n):
        CC[s, i] = 1.0 + _combination(arow, h, i, CC, D, S, law.gamma[i], law.varsigma, dk)
        psi = CC[s, i] * U[s, i]
        for k in range(7):
            D[s, k, i] = dk[k]
            if dk[k] != 0.0:
                psi += dk[k] * G[k, s]
        tau[i] = nn_torque(
            z1[i], S[s, i], law.K0[i], law.Z1S[i], law.K1[i], law.mu_plus[i], law.mu_minus[i], psi, law.feedback[i]
        )
        S[s, i] = law_signal(S[s, i], law.tanh_law)
    kf = KF[s]
    for i in range(n):
        kf[i] = yf[n + i]
    if w.observer:
        for i in range(n):
            kf[2 * n + i], kf[3 * n + i] = observer_rate(yf[2 * n + i], yf[3 * n + i], yf[i], w.lambda1, w.rho[i])


@njit(cache=True, fastmath=_FM)
def dopri_theta_error(h, w, rtol, atol):
    """Sum over the weights of the scaled squared error, from the coefficients alone.

    The error of joint i's weights, h sum_j e_j theta'_j = ec theta_n + sum_k ed_k phi_k, has its
    squared norm from TN, U and the Gram matrix G; it is scaled by atol + rtol r_i, where r_i is
    the larger RMS entry of theta_n,i and theta_{n+1},i (scipy scales each entry by its own
    magnitude; the RMS is the same scale on average)."""
    law, CC, D, S, U, G, TN, ed = w.law, w.CC, w.D, w.S, w.U, w.G, w.TN, w.dk
    ell = w.TH.shape[1]
    total = 0.0
    for i in range(w.n):
        ec = _combination(w.E, h, i, CC, D, S, law.gamma[i], law.varsigma, ed)
        c6 = CC[6, i]
        sq_err = ec * ec * TN[i]
        sq_new = c6 * c6 * TN[i]
        for k in range(7):
            sq_err += 2.0 * ec * ed[k] * U[k, i]
            sq_new += 2.0 * c6 * D[6, k, i] * U[k, i]
            for m in range(7):
                sq_err += ed[k] * ed[m] * G[k, m]
                sq_new += D[6, k, i] * D[6, m, i] * G[k, m]
        rms = math.sqrt(max(TN[i], sq_new, 0.0) / ell)
        sc = atol + rtol * rms
        total += max(sq_err, 0.0) / (sc * sc)
    return total


@njit(cache=True, fastmath=_FM)
def dopri_fast_error(h, w, yf1, rtol, atol):
    """Sum of squared scaled errors of the fast states (scipy's RK45 scaling), ``yf1`` the new."""
    E, KF, yf0 = w.E, w.KF, w.yf
    s = 0.0
    for p in range(yf0.shape[0]):
        acc = 0.0
        for j in range(7):
            acc += E[j] * KF[j, p]
        r = h * acc / (atol + rtol * max(abs(yf0[p]), abs(yf1[p])))
        s += r * r
    return s


@njit(cache=True, fastmath=_FM)
def dopri_accept(w):
    """theta_{n+1} = C[6] theta_n + sum_k D[6, k] phi_k, in place; stage 6 becomes stage 0."""
    TH, PHI, FS, CC, D, TN, U, G, S = w.TH, w.PHI, w.FS, w.CC, w.D, w.TN, w.U, w.G, w.S
    n, ell = TH.shape
    for i in range(n):
        c = CC[6, i]
        d0, d1, d2, d3, d4, d5 = D[6, 0, i], D[6, 1, i], D[6, 2, i], D[6, 3, i], D[6, 4, i], D[6, 5, i]
        p0, p1, p2, p3, p4, p5 = PHI[0], PHI[1], PHI[2], PHI[3], PHI[4], PHI[5]
        row = TH[i]
        sq = 0.0
        for j in range(ell):
            x = c * row[j] + d0 * p0[j] + d1 * p1[j] + d2 * p2[j] + d3 * p3[j] + d4 * p4[j] + d5 * p5[j]
            row[j] = x
            sq += x * x
        TN[i] = sq
    # psi_6 = theta_{n+1} . phi_6 is the next step's U[0]
    for i in range(n):
        psi = CC[6, i] * U[6, i]
        for k in range(7):
            psi += D[6, k, i] * G[k, 6]
        U[0, i] = psi
        CC[0, i] = 1.0
        S[0, i] = S[6, i]
        for k in range(7):
            D[0, k, i] = 0.0
    for j in range(ell):
        PHI[0, j] = PHI[6, j]
    FS[0] = FS[6]
    G[0, 0] = G[6, 6]


@njit(cache=True, fastmath=_FM)
def dopri_dense(x, h, w):
    """Dense output at t_n + x h of the step just computed: the fast state into ``w.yf_x`` and
    the coefficients of theta(x) into ``w.cx`` (n) and ``w.dx`` (7, n); ``w.wbuf`` receives the
    weights of the stages."""
    pmat, wbuf, yf0, KF, yf_x, law, dk = w.pmat, w.wbuf, w.yf, w.KF, w.yf_x, w.law, w.dk
    for j in range(7):
        wbuf[j] = x * (pmat[j, 0] + x * (pmat[j, 1] + x * (pmat[j, 2] + x * pmat[j, 3])))
    for p in range(yf0.shape[0]):
        acc = 0.0
        for j in range(7):
            acc += wbuf[j] * KF[j, p]
        yf_x[p] = yf0[p] + h * acc
    for i in range(w.n):
        w.cx[i] = 1.0 + _combination(wbuf, h, i, w.CC, w.D, w.S, law.gamma[i], law.varsigma, dk)
        for k in range(7):
            w.dx[k, i] = dk[k]


@njit(cache=True, fastmath=_FM)
def dopri_output(t, yf, w):
    """Torque, z1, z2, ||theta_i|| and the velocity used (into ``w.tau``, ``w.z1``, ``w.z2``,
    ``w.norms``, ``w.v``), at a fast state ``yf`` and weights ``theta = cx theta_n + sum_k dx[k]
    phi_k``."""
    n, law, net = w.n, w.law, w.net
    cx, dx, TH, TN, U, G, FS, PHI, FX = w.cx, w.dx, w.TH, w.TN, w.U, w.G, w.FS, w.PHI, w.FX
    phi = w.phi_x
    _velocity(w, yf, w.v)
    errors_and_z(t, yf[:n], w.v, law, net.zz, w.z1, w.z2)
    rbf_phi(net.zz, net, phi, FX)
    gx = np.zeros(7)
    for k in range(7):
        used = False
        for i in range(n):
            used = used or dx[k, i] != 0.0
        if used:
            gx[k] = _gram(FS[k], FX) if net.grid else _dot(PHI[k], phi)
    for i in range(n):
        psi = cx[i] * _dot(TH[i], phi)
        sq = cx[i] * cx[i] * TN[i]
        for k in range(7):
            if dx[k, i] != 0.0:
                psi += dx[k, i] * gx[k]
                sq += 2.0 * cx[i] * dx[k, i] * U[k, i]
                for l2 in range(7):
                    sq += dx[k, i] * dx[l2, i] * G[k, l2]
        w.norms[i] = math.sqrt(max(sq, 0.0))
        w.tau[i] = nn_torque(
            w.z1[i], w.z2[i], law.K0[i], law.Z1S[i], law.K1[i], law.mu_plus[i], law.mu_minus[i], psi, law.feedback[i]
        )


@njit(cache=True, fastmath=_FM, inline="always")
def record_row(cols, k, t, law, observer, yx, z1, z2, tau, v, norms):
    """Row ``k`` of a recorder's arrays ``cols`` (bundles.Columns) at ``t`` [s]: the fast state
    ``yx = [q, q', ...]``, the law's reference there, z1, z2, the torque, the weight norms and,
    with an observer, the velocity estimate ``v``. Both engines record through it."""
    n = z1.shape[0]
    seg, u, hold = ref_segment(law, t)
    for i in range(n):
        qd, dqd, _ = ref_at(law, t, i, seg, u, hold)
        cols.q[k, i] = yx[i]
        cols.dq[k, i] = yx[n + i]
        cols.q_d[k, i] = qd
        cols.dq_d[k, i] = dqd
        cols.z1[k, i] = z1[i]
        cols.z2[k, i] = z2[i]
        cols.mu[k, i] = tau[i]
        cols.theta_norm[k, i] = norms[i]
        if observer:
            cols.dq_hat[k, i] = v[i]


@njit(cache=True, fastmath=_FM)
def dopri_record(k, t, yf, w, cols):
    """dopri_output at ``yf``, written with the reference at ``t`` [s] into row ``k`` of the
    recorder's arrays ``cols`` (:func:`record_row`)."""
    dopri_output(t, yf, w)
    record_row(cols, k, t, w.law, w.observer, yf, w.z1, w.z2, w.tau, w.v, w.norms)
