"""Compiled kernels (numba) for the model-free controllers and the Runge-Kutta engine.

They compute exactly what :mod:`armbound.control.numerics`, :mod:`armbound.control.rbf` and
:mod:`armbound.control.neural` compute with NumPy (the tests compare the two), in loops that
neither allocate nor leave the CPU cache. No dynamics library is imported here.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .constants import SERIES_THRESHOLD as _SERIES

_LOG2 = math.log(2.0)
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


@njit(cache=True, inline="always")
def _da_over_k(z):
    """(dA/dz) / k, as armbound.control.numerics.a_derivative."""
    if abs(z) < _SERIES:
        z2 = z * z
        return 0.5 + z2 * (0.25 - z2 / 12.0)
    t = math.tanh(z)
    e = math.exp(-2.0 * abs(z))
    sech2 = 4.0 * e / ((1.0 + e) * (1.0 + e))
    return 1.0 - _logcosh(z) * sech2 / (t * t)


@njit(cache=True, inline="always")
def ref_segment(t, RK, RPER):
    """``(segment, u, hold)`` of a piecewise reference at ``t`` [s] (armbound.control.reference.Piecewise):
    the time wrapped into one cycle when ``RPER > 0``, and ``hold`` where it rests before the
    first knot or after the last (``u`` then points at that end)."""
    m = RK.shape[0] - 1
    t0 = RK[0]
    tt = t
    if RPER > 0.0:
        tt = t0 + (t - t0) - RPER * math.floor((t - t0) / RPER)
    if tt <= t0:
        return 0, 0.0, True
    if tt >= RK[m]:
        return m - 1, RK[m] - RK[m - 1], True
    seg = np.searchsorted(RK, tt, side="right") - 1
    if seg > m - 1:
        seg = m - 1
    return seg, tt - RK[seg], False


@njit(cache=True, inline="always")
def ref_at(t, i, amp, omega, phase, offset, RK, RC, seg, u, hold):
    """``(q_d, q_d', q_d'')`` of joint ``i`` at ``t`` [s]: the sinusoid when ``RK`` is None (a
    branch numba removes at compile time), else segment ``seg`` of the piecewise quintic at local
    time ``u`` (from :func:`ref_segment`)."""
    if RK is None:
        arg = omega[i] * t + phase[i]
        s, c = math.sin(arg), math.cos(arg)
        return amp[i] * s + offset[i], amp[i] * omega[i] * c, -amp[i] * omega[i] * omega[i] * s
    c = RC[seg, i]
    q = ((((c[0] * u + c[1]) * u + c[2]) * u + c[3]) * u + c[4]) * u + c[5]
    if hold:
        return q, 0.0, 0.0
    dq = (((5.0 * c[0] * u + 4.0 * c[1]) * u + 3.0 * c[2]) * u + 2.0 * c[3]) * u + c[4]
    ddq = ((20.0 * c[0] * u + 12.0 * c[1]) * u + 6.0 * c[2]) * u + 2.0 * c[3]
    return q, dq, ddq


@njit(cache=True)
def backstep_errors(t, q, dq, K, amp, omega, phase, offset, RK, RC, RPER, z1, z2, alpha, dalpha):
    """z1, z2, alpha and alpha' (eq. 16-18) for the reference (sinusoid or piecewise), into the
    buffers."""
    seg, u, hold = (0, 0.0, False) if RK is None else ref_segment(t, RK, RPER)
    for i in range(q.shape[0]):
        qd, dqd, ddqd = ref_at(t, i, amp, omega, phase, offset, RK, RC, seg, u, hold)
        e1 = q[i] - qd
        z1[i] = e1
        alpha[i] = dqd - K[i] * _a_over_k(e1)
        z2[i] = dq[i] - alpha[i]
        dalpha[i] = -K[i] * _da_over_k(e1) * (dq[i] - dqd) + ddqd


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


@njit(cache=True)
def rbf_phi(zz, sel, shift, inv_scale, zs, levels, centres, inv_eta2, grid, normalize, phi, work, f):
    """phi at the network inputs ``zs[k] = (zz[sel[k]] - shift[k]) * inv_scale[k]`` into ``phi``
    (length l). ``grid``: centres are the tensor grid of ``levels`` (d x m, itertools.product
    order) with the single width ``inv_eta2[0]``, and the d x m one-dimensional factors (phi is
    their Kronecker product) are left in ``f``; else direct sum (``f`` unused)."""
    for k in range(sel.shape[0]):
        zs[k] = (zz[sel[k]] - shift[k]) * inv_scale[k]
    zz = zs
    ell = phi.shape[0]
    tiny = 1e-300
    if grid:
        d, m = levels.shape
        inv = inv_eta2[0]
        for k in range(d):
            for i in range(m):
                e = zz[k] - levels[k, i]
                f[k, i] = math.exp(-e * e * inv)
        if normalize:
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
        d = centres.shape[1]
        for j in range(ell):
            s = 0.0
            for k in range(d):
                e = zz[k] - centres[j, k]
                s += e * e
            phi[j] = math.exp(-s * inv_eta2[j])
        if normalize:
            total = 0.0
            for j in range(ell):
                total += phi[j]
            inv = 1.0 / max(total, tiny)
            for j in range(ell):
                phi[j] *= inv


@njit(cache=True, inline="always")
def _errors_and_z(t, q, v, K, amp, omega, phase, offset, RK, RC, RPER, z1, z2, zz):
    """z1 = q - q_d, z2 = v - alpha (eq. 16-18) and Z = [q, v, z1, z2, q_d, q_d'] (6n) into the
    buffers, for the reference (sinusoid or piecewise); ``v`` is the measured or the estimated
    velocity."""
    n = q.shape[0]
    seg, u, hold = (0, 0.0, False) if RK is None else ref_segment(t, RK, RPER)
    for i in range(n):
        qd, dqd, _ = ref_at(t, i, amp, omega, phase, offset, RK, RC, seg, u, hold)
        e1 = q[i] - qd
        z1[i] = e1
        z2[i] = v[i] - (dqd - K[i] * _a_over_k(e1))
        zz[i] = q[i]
        zz[n + i] = v[i]
        zz[2 * n + i] = e1
        zz[3 * n + i] = z2[i]
        zz[4 * n + i] = qd
        zz[5 * n + i] = dqd


@njit(cache=True, inline="always")
def _bounded(z1, z2, k1, mu_plus, mu_minus, psi):
    """Eq. (30): -tanh z1 - k1 tanh z2 + B tanh(psi / B), summed in the bounds' order."""
    b = mu_plus if psi >= 0.0 else mu_minus
    return (-math.tanh(z1) - k1 * math.tanh(z2)) + b * math.tanh(psi / b)


@njit(cache=True, fastmath=_FM)
def nn_control(
    t,
    q,
    v,
    theta,
    K,
    K1,
    mup,
    mum,
    amp,
    omega,
    phase,
    offset,
    RK,
    RC,
    RPER,
    sel,
    shift,
    inv_scale,
    zs,
    levels,
    centres,
    inv_eta2,
    grid,
    normalize,
    zz,
    phi,
    work,
    tau,
    z1,
    z2,
):
    """Torque of eq. (30) (v = measured q') or (43) (v = observer estimate) into ``tau``;
    z1, z2 and phi(Z) are left in their buffers for the adaptation law."""
    n = q.shape[0]
    ell = phi.shape[0]
    _errors_and_z(t, q, v, K, amp, omega, phase, offset, RK, RC, RPER, z1, z2, zz)
    rbf_phi(
        zz, sel, shift, inv_scale, zs, levels, centres, inv_eta2, grid, normalize, phi, work, np.empty(levels.shape)
    )
    for i in range(n):
        psi = 0.0
        for j in range(ell):
            psi += theta[i * ell + j] * phi[j]
        tau[i] = _bounded(z1[i], z2[i], K1[i], mup[i], mum[i], psi)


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


@njit(cache=True)
def nn_step(
    t,
    q,
    v,
    theta,
    K,
    K1,
    mup,
    mum,
    amp,
    omega,
    phase,
    offset,
    RK,
    RC,
    RPER,
    sel,
    shift,
    inv_scale,
    zs,
    levels,
    centres,
    inv_eta2,
    grid,
    normalize,
    gamma,
    varsigma,
    tanh_law,
    dt,
    zz,
    phi,
    work,
    tau,
    z1,
    z2,
):
    """Sampled-data step: torque at (t, q, v) into ``tau``, then the weights advanced over ``dt``
    with phi and the law's signal (z2, or tanh z2 with ``tanh_law``) held (exact for the linear law
    (32) under zero-order hold). Returns False,
    touching nothing, when t, q or v is not finite."""
    n = q.shape[0]
    ell = phi.shape[0]
    if not math.isfinite(t):
        return False
    for i in range(n):
        if not (math.isfinite(q[i]) and math.isfinite(v[i])):
            return False
    nn_control(
        t,
        q,
        v,
        theta,
        K,
        K1,
        mup,
        mum,
        amp,
        omega,
        phase,
        offset,
        RK,
        RC,
        RPER,
        sel,
        shift,
        inv_scale,
        zs,
        levels,
        centres,
        inv_eta2,
        grid,
        normalize,
        zz,
        phi,
        work,
        tau,
        z1,
        z2,
    )
    for i in range(n):
        gs = gamma[i] * varsigma * dt
        if gs > 1e-12:
            decay = math.exp(-gs)
            gain = gamma[i] * (-math.expm1(-gs)) / (gamma[i] * varsigma)
        else:
            decay = 1.0 - gs
            gain = gamma[i] * dt * (1.0 - 0.5 * gs)
        zi = math.tanh(z2[i]) if tanh_law else z2[i]
        base = i * ell
        for j in range(ell):
            theta[base + j] = decay * theta[base + j] - gain * phi[j] * zi
    return True


# --- Dormand-Prince on the closed loop with the weights kept in coefficient form ------------
#
# The weights obey the linear law theta_i' = -gamma_i (z2_i phi + varsigma theta_i), so every
# Runge-Kutta stage value of theta_i lies in span{theta_n,i, phi_0, ..., phi_6}, where phi_k is
# the activation vector at stage k:  theta_s,i = C[s, i] theta_n,i + sum_k D[s, k, i] phi_k.
# The stage estimate psi_s,i = theta_s,i . phi_s then needs only U[s, i] = theta_n,i . phi_s and
# the Gram matrix G[k, s] = phi_k . phi_s, and theta is formed once per accepted step. This is
# the same Dormand-Prince method on the full state, in O(l) work per stage instead of O(n l).


@njit(cache=True, fastmath=_FM)
def _dot(a, b):
    s = 0.0
    for j in range(a.shape[0]):
        s += a[j] * b[j]
    return s


@njit(cache=True, fastmath=_FM)
def g_stage(
    s,
    t,
    h,
    arow,
    yf0,
    KF,
    yf,
    n,
    observer,
    lam,
    rho,
    P,
    RK,
    RC,
    RPER,
    varsigma,
    tanh_law,
    sel,
    shift,
    inv_scale,
    zs,
    levels,
    centres,
    inv_eta2,
    grid,
    normalize,
    TH,
    PHI,
    FS,
    work,
    U,
    G,
    CC,
    D,
    Z2,
    zz,
    tau,
    z1,
    v,
):
    """Stage ``s`` at time ``t`` (``rho``: the observer's time scale per joint [s]; ``tanh_law``:
    the law adapts on tanh z2, so Z2[s] holds tanh z2 once the torque is computed): fast state ``yf
    = yf0 + h sum_j arow[j] KF[j]`` (q, q' and the observer), phi_s, U[s], G[:s+1, s], C[s], D[s],
    z2_s and the torque; writes KF[s] except the q'' entries, which the caller fills from the plant.
    ``P`` rows: K, K1, mu+, mu-, amplitude, omega, phase, offset, gamma. For grid layouts ``FS[s]``
    keeps phi_s's factors,
    and the Gram entries are products of factor dots (O(d m) instead of O(l))."""
    m = yf0.shape[0]
    for p in range(m):
        acc = 0.0
        for j in range(7):
            c = arow[j]
            if c != 0.0:
                acc += c * KF[j, p]
        yf[p] = yf0[p] + h * acc
    for i in range(n):
        v[i] = yf[3 * n + i] / rho[i] if observer else yf[n + i]
    _errors_and_z(t, yf[:n], v, P[0], P[4], P[5], P[6], P[7], RK, RC, RPER, z1, Z2[s], zz)
    phi = PHI[s]
    rbf_phi(zz, sel, shift, inv_scale, zs, levels, centres, inv_eta2, grid, normalize, phi, work, FS[s])
    for k in range(s + 1):
        G[k, s] = _gram(FS[k], FS[s]) if grid else _dot(PHI[k], phi)
        G[s, k] = G[k, s]
    for i in range(n):
        U[s, i] = _dot(TH[i], phi)
    # coefficients of theta_s in span{theta_n, phi_0..phi_{s-1}}
    for i in range(n):
        gam = P[8, i]
        csum = 0.0
        for j in range(7):
            if arow[j] != 0.0:
                csum += arow[j] * CC[j, i]
        CC[s, i] = 1.0 - h * gam * varsigma * csum
        for k in range(7):
            dsum = 0.0
            for j in range(7):
                if arow[j] != 0.0:
                    dsum += arow[j] * D[j, k, i]
            D[s, k, i] = -h * gam * (varsigma * dsum + arow[k] * Z2[k, i])
        psi = CC[s, i] * U[s, i]
        for k in range(7):
            if D[s, k, i] != 0.0:
                psi += D[s, k, i] * G[k, s]
        tau[i] = _bounded(z1[i], Z2[s, i], P[1, i], P[2, i], P[3, i], psi)
        if tanh_law:  # from here on Z2[s] is the law's signal (the torque above took z2 itself)
            Z2[s, i] = math.tanh(Z2[s, i])
    kf = KF[s]
    for i in range(n):
        kf[i] = yf[n + i]
    if observer:
        for i in range(n):
            inv = 1.0 / rho[i]
            p1 = yf[2 * n + i]
            p2 = yf[3 * n + i]
            kf[2 * n + i] = p2 * inv
            kf[3 * n + i] = (yf[i] - p1 - lam * p2) * inv


@njit(cache=True, fastmath=_FM)
def g_theta_error(h, e, P, varsigma, CC, D, Z2, U, G, TN, ell, rtol, atol):
    """Sum over the weights of the scaled squared error, from the coefficients alone.

    The error of joint i's weights, h sum_j e_j theta'_j = ec theta_n + sum_k ed_k phi_k, has its
    squared norm from TN, U and the Gram matrix G; it is scaled by atol + rtol r_i, where r_i is
    the larger RMS entry of theta_n,i and theta_{n+1},i (scipy scales each entry by its own
    magnitude; the RMS is the same scale on average)."""
    n = CC.shape[1]
    total = 0.0
    ed = np.zeros(7)
    d6 = np.zeros(7)
    for i in range(n):
        gam = P[8, i]
        csum = 0.0
        for j in range(7):
            csum += e[j] * CC[j, i]
        ec = -h * gam * varsigma * csum
        for k in range(7):
            dsum = 0.0
            for j in range(7):
                dsum += e[j] * D[j, k, i]
            ed[k] = -h * gam * (varsigma * dsum + e[k] * Z2[k, i])
            d6[k] = D[6, k, i]
        c6 = CC[6, i]
        sq_err = ec * ec * TN[i]
        sq_new = c6 * c6 * TN[i]
        for k in range(7):
            sq_err += 2.0 * ec * ed[k] * U[k, i]
            sq_new += 2.0 * c6 * d6[k] * U[k, i]
            for m in range(7):
                sq_err += ed[k] * ed[m] * G[k, m]
                sq_new += d6[k] * d6[m] * G[k, m]
        rms = math.sqrt(max(TN[i], sq_new, 0.0) / ell)
        sc = atol + rtol * rms
        total += max(sq_err, 0.0) / (sc * sc)
    return total


@njit(cache=True, fastmath=_FM)
def g_fast_error(h, e, yf0, yf1, KF, rtol, atol):
    """Sum of squared scaled errors of the fast states (scipy's RK45 scaling)."""
    s = 0.0
    for p in range(yf0.shape[0]):
        acc = 0.0
        for j in range(7):
            acc += e[j] * KF[j, p]
        r = h * acc / (atol + rtol * max(abs(yf0[p]), abs(yf1[p])))
        s += r * r
    return s


@njit(cache=True, fastmath=_FM)
def g_accept(TH, PHI, FS, CC, D, TN, U, G, Z2):
    """theta_{n+1} = C[6] theta_n + sum_k D[6, k] phi_k, in place; stage 6 becomes stage 0."""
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
        Z2[0, i] = Z2[6, i]
        for k in range(7):
            D[0, k, i] = 0.0
    for j in range(ell):
        PHI[0, j] = PHI[6, j]
    FS[0] = FS[6]
    G[0, 0] = G[6, 6]


@njit(cache=True, fastmath=_FM)
def g_dense(x, h, pmat, n, P, varsigma, CC, D, Z2, U, G, TN, TH, PHI, phi_x, yf0, KF, yf_x, wbuf, cx, dx):
    """Dense output at t_n + x h: the fast state into ``yf_x`` and the coefficients of theta(x)
    into ``cx`` (n) and ``dx`` (7, n); returns nothing. ``wbuf`` (7) receives the weights."""
    for j in range(7):
        wbuf[j] = x * (pmat[j, 0] + x * (pmat[j, 1] + x * (pmat[j, 2] + x * pmat[j, 3])))
    for p in range(yf0.shape[0]):
        acc = 0.0
        for j in range(7):
            acc += wbuf[j] * KF[j, p]
        yf_x[p] = yf0[p] + h * acc
    for i in range(n):
        gam = P[8, i]
        csum = 0.0
        for j in range(7):
            csum += wbuf[j] * CC[j, i]
        cx[i] = 1.0 - h * gam * varsigma * csum
        for k in range(7):
            dsum = 0.0
            for j in range(7):
                dsum += wbuf[j] * D[j, k, i]
            dx[k, i] = -h * gam * (varsigma * dsum + wbuf[k] * Z2[k, i])


@njit(cache=True, fastmath=_FM)
def g_output(
    t,
    yf,
    n,
    observer,
    rho,
    P,
    RK,
    RC,
    RPER,
    sel,
    shift,
    inv_scale,
    zs,
    levels,
    centres,
    inv_eta2,
    grid,
    normalize,
    TH,
    PHI,
    FS,
    FX,
    cx,
    dx,
    G,
    U,
    TN,
    zz,
    phi,
    work,
    tau,
    z1,
    z2,
    norms,
    v,
):
    """Torque, z1, z2, ||theta_i|| and the velocity used, at a fast state ``yf`` and weights
    ``theta = cx theta_n + sum_k dx[k] phi_k``."""
    for i in range(n):
        v[i] = yf[3 * n + i] / rho[i] if observer else yf[n + i]
    _errors_and_z(t, yf[:n], v, P[0], P[4], P[5], P[6], P[7], RK, RC, RPER, z1, z2, zz)
    rbf_phi(zz, sel, shift, inv_scale, zs, levels, centres, inv_eta2, grid, normalize, phi, work, FX)
    gx = np.zeros(7)
    for k in range(7):
        used = False
        for i in range(n):
            used = used or dx[k, i] != 0.0
        if used:
            gx[k] = _gram(FS[k], FX) if grid else _dot(PHI[k], phi)
    for i in range(n):
        psi = cx[i] * _dot(TH[i], phi)
        sq = cx[i] * cx[i] * TN[i]
        for k in range(7):
            if dx[k, i] != 0.0:
                psi += dx[k, i] * gx[k]
                sq += 2.0 * cx[i] * dx[k, i] * U[k, i]
                for l2 in range(7):
                    sq += dx[k, i] * dx[l2, i] * G[k, l2]
        norms[i] = math.sqrt(max(sq, 0.0))
        tau[i] = _bounded(z1[i], z2[i], P[1, i], P[2, i], P[3, i], psi)


@njit(cache=True, fastmath=_FM)
def g_record(
    k,
    t,
    yf,
    n,
    observer,
    rho,
    P,
    RK,
    RC,
    RPER,
    sel,
    shift,
    inv_scale,
    zs,
    levels,
    centres,
    inv_eta2,
    grid,
    normalize,
    TH,
    PHI,
    FS,
    FX,
    cx,
    dx,
    G,
    U,
    TN,
    zz,
    phi,
    work,
    tau,
    z1,
    z2,
    norms,
    v,
    Q,
    DQ,
    QD,
    DQD,
    Z1,
    Z2o,
    MU,
    TNORM,
    DQH,
):
    """g_output at ``yf`` and the reference at ``t``, written into row ``k`` of the recorder's
    arrays (``DQH`` is written only with an observer)."""
    g_output(
        t,
        yf,
        n,
        observer,
        rho,
        P,
        RK,
        RC,
        RPER,
        sel,
        shift,
        inv_scale,
        zs,
        levels,
        centres,
        inv_eta2,
        grid,
        normalize,
        TH,
        PHI,
        FS,
        FX,
        cx,
        dx,
        G,
        U,
        TN,
        zz,
        phi,
        work,
        tau,
        z1,
        z2,
        norms,
        v,
    )
    seg, u, hold = (0, 0.0, False) if RK is None else ref_segment(t, RK, RPER)
    for i in range(n):
        qd, dqd, _ = ref_at(t, i, P[4], P[5], P[6], P[7], RK, RC, seg, u, hold)
        Q[k, i] = yf[i]
        DQ[k, i] = yf[n + i]
        QD[k, i] = qd
        DQD[k, i] = dqd
        Z1[k, i] = z1[i]
        Z2o[k, i] = z2[i]
        MU[k, i] = tau[i]
        TNORM[k, i] = norms[i]
        if observer:
            DQH[k, i] = v[i]


@njit(cache=True, fastmath=_FM)
def mb_torque(t, q, dq, Mq, Cq, Gq, K, K1, mup, mum, amp, omega, phase, offset, RK, RC, RPER, tau, z1, z2):
    """Eq. (23) with the model's M(q), C(q, q'), G(q) given: ``f = G + C alpha + M alpha'``
    clipped into [mu-, mu+] (the paper's ``B tanh(B^-1 psi)`` where it is defined), plus
    ``-tanh z1 - K1 tanh z2``, into ``tau``; z1, z2 into their buffers. Returns False, with
    ``tau`` not finite, when an input or the torque is not finite."""
    n = q.shape[0]
    if not math.isfinite(t):
        return False
    for i in range(n):
        if not (math.isfinite(q[i]) and math.isfinite(dq[i])):
            return False
    alpha = np.empty(n)
    dalpha = np.empty(n)
    backstep_errors(t, q, dq, K, amp, omega, phase, offset, RK, RC, RPER, z1, z2, alpha, dalpha)
    ok = True
    for i in range(n):
        f = Gq[i]
        for j in range(n):
            f += Cq[i, j] * alpha[j] + Mq[i, j] * dalpha[j]
        term = min(max(f, mum[i]), mup[i])
        tau[i] = (-math.tanh(z1[i]) - K1[i] * math.tanh(z2[i])) + term
        ok = ok and math.isfinite(tau[i])
    return ok
