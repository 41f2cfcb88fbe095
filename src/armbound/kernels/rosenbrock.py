"""Compiled kernels (numba) of the implicit engine: RODAS4 on the closed loop of the NN controllers,
with the weights in coefficient form and the linear systems solved through a Schur complement.

The closed loop is ``x' = f(t, x, psi)``, ``psi_i = theta_i . phi(Z(t, x))`` for the fast state
``x = [q, q', (pi1, pi2)]`` (m entries), and ``theta_i' = -gamma_i (s_i phi + varsigma theta_i)``
with ``s_i = z2_i`` (or ``tanh z2_i``). Its Jacobian has the blocks

* ``J_xx = df/dx + sum_i b_i dpsi_i/dx`` (m x m), with ``b_i = df/dpsi_i`` and
  ``dpsi_i/dx = theta_i^T dphi/dx``; the plant's part from Pinocchio's ABA derivatives;
* ``J_x,theta_i = b_i phi^T`` (rank one per joint);
* ``J_theta_i,x = -gamma_i (phi ds_i/dx + s_i dphi/dx)``;
* ``J_theta_i,theta_j = -gamma_i varsigma delta_ij I`` (diagonal).

A Rosenbrock stage solves ``(1 / (h gamma) I - J) u = r``. Eliminating the weights' block (it is
diagonal) leaves an m x m system for ``u_x`` (the Schur complement), and the weights' part
follows as a combination of ``r_theta``, ``phi`` and ``dphi/dx u_x``. Every weight vector that
occurs (stage values, stage increments, error, dense output) therefore lies in
``span{theta_n,i, phi_0, ..., phi_5, dphi/dxi_c}``: the activations at the six stages and the
derivatives of phi along the state entries (and time) the network reads. The kernels keep the
coefficients of that span, the Gram matrix of its vectors and their products with ``theta_n``;
the weights themselves are formed once per accepted step. No dense ``(m + n l)^2`` matrix exists.

Stages are numbered 0 to 5; basis rows ``0..5`` of ``BV`` hold the stage activations and rows
``6 + c`` the derivative of phi along the active column ``cols[c]`` (``cols[c] == m``: time).
No dynamics library is imported here: the plant's derivatives come in as arrays.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .equations import (
    da_over_k,
    law_rate,
    law_signal,
    network_psi,
    nn_torque,
    observer_estimate,
    observer_rate,
    sech2,
)
from .loop import _FM, _dot, errors_and_z, rbf_phi, record_row, ref_at, ref_segment

# RODAS4 (Hairer and Wanner, Solving ODEs II, rodas.f, METH = 1): stiffly accurate, L-stable,
# order 4 with an embedded order-3 solution whose difference is the last stage increment.
GAMMA = 0.25
A = np.zeros((6, 6))
A[1, 0] = 1.544
A[2, :2] = (0.9466785280815826, 0.2557011698983284)
A[3, :3] = (3.314825187068521, 2.896124015972201, 0.9986419139977817)
A[4, :4] = (1.221224509226641, 6.019134481288629, 12.53708332932087, -0.6878860361058950)
A[5, :5] = (*A[4, :4], 1.0)
C = np.zeros((6, 6))
C[1, 0] = -5.6688
C[2, :2] = (-2.430093356833875, -0.2063599157091915)
C[3, :3] = (-0.1073529058151375, -9.594562251023355, -20.47028614809616)
C[4, :4] = (7.496443313967647, -10.24680431464352, -33.99990352819905, 11.70890893206160)
C[5, :5] = (8.083246795921522, -7.981132988064893, -31.52159432874371, 16.31930543123136, -6.058818238834054)
ALPHA = np.array([0.0, 0.386, 0.21, 0.63, 1.0, 1.0])  # stage times t + ALPHA h
DT = np.array([0.25, -0.1043, 0.1035, -0.3620000000000023e-01, 0.0, 0.0])  # of h f_t
M = np.array([*A[4, :4], 1.0, 1.0])  # y_{n+1} = y_n + sum M_k u_k; the error is u_5
# dense output: y(s) = (1 - s) y_n + s (y_{n+1} + (1 - s) (sum D2_k u_k + s sum D3_k u_k))
D2 = np.array([10.12623508344586, -7.487995877610167, -34.80091861555747, -7.992771707568823, 1.025137723295662, 0.0])
D3 = np.array([-0.6762803392801253, 6.087714651680015, 16.43084320892478, 24.76722511418386, -6.594389125716872, 0.0])
STAGES = 6


@njit(cache=True, error_model="numpy")
def lu_factor(a, piv):
    """LU factorisation with partial pivoting of the square ``a``, in place; ``piv`` receives
    the row swaps. Returns False when a pivot is zero or not finite."""
    m = a.shape[0]
    for k in range(m):
        p = k
        big = abs(a[k, k])
        for i in range(k + 1, m):
            if abs(a[i, k]) > big:
                big = abs(a[i, k])
                p = i
        piv[k] = p
        if not (big > 0.0 and math.isfinite(big)):
            return False
        if p != k:
            for j in range(m):
                a[k, j], a[p, j] = a[p, j], a[k, j]
        inv = 1.0 / a[k, k]
        for i in range(k + 1, m):
            f = a[i, k] * inv
            a[i, k] = f
            if f != 0.0:
                for j in range(k + 1, m):
                    a[i, j] -= f * a[k, j]
    return True


@njit(cache=True, error_model="numpy")
def lu_solve(a, piv, b):
    """Solve ``a x = b`` in place in ``b`` from :func:`lu_factor`'s result."""
    m = a.shape[0]
    for k in range(m):
        p = piv[k]
        if p != k:
            b[k], b[p] = b[p], b[k]
    for i in range(m):
        s = b[i]
        for j in range(i):
            s -= a[i, j] * b[j]
        b[i] = s
    for i in range(m - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, m):
            s -= a[i, j] * b[j]
        b[i] = s / a[i, i]


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _grid_products(w, F, out, nbasis):
    """Products of the grid activation with factors ``F`` (phi_F = kron F[k]) with the basis
    rows: stage rows ``b < nbasis`` from their factors, derivative rows from GC and MU, into
    ``out[b]`` (O(d^2 L) each instead of O(l))."""
    d = F.shape[0]
    nc = w.cols.shape[0]
    g = np.empty(d)
    for b in range(nbasis):
        p = 1.0
        for k in range(d):
            p *= _dot(w.FS[b, k], F[k])
        out[b] = p
    # A_c . phi_F = sum_k (GC[c, k] . F[k]) prod_{k' != k} (F_0[k'] . F[k'])
    for k in range(d):
        g[k] = _dot(w.FS[0, k], F[k])
    p0 = 1.0
    for k in range(d):
        p0 *= g[k]
    for c in range(nc):
        acc = 0.0
        for k in range(d):
            term = _dot(w.GC[c, k], F[k])
            for k2 in range(d):
                if k2 != k:
                    term *= g[k2]
            acc += term
        out[STAGES + c] = acc - w.MU[c] * p0


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _stage_products(w, i, nbasis):
    """TU[i] = theta_n . BV[i] and the Gram entries of BV[i] with the stage rows below it and,
    when ``nbasis`` includes them, the derivative rows, and GB[i, i]."""
    phi = w.BV[i]
    for j in range(w.n):
        w.TU[i, j] = _dot(w.TH[j], phi)
    nb = w.GB.shape[0]
    if w.net.grid:
        buf = np.empty(nb)
        _grid_products(w, w.FS[i], buf, i + 1)
        for b in range(i + 1):
            w.GB[b, i] = buf[b]
            w.GB[i, b] = buf[b]
        if nbasis > STAGES:
            for b in range(STAGES, nb):
                w.GB[b, i] = buf[b]
                w.GB[i, b] = buf[b]
        return
    for b in range(i):
        w.GB[b, i] = _dot(w.BV[b], phi)
        w.GB[i, b] = w.GB[b, i]
    if nbasis > STAGES:
        for b in range(STAGES, nb):
            w.GB[b, i] = _dot(w.BV[b], phi)
            w.GB[i, b] = w.GB[b, i]
    w.GB[i, i] = _dot(phi, phi)


@njit(cache=True, inline="always")
def _errors(w, t, yx):
    """The velocity used, z1, z2 (eq. 16-18) and Z = [q, v, z1, z2, q_d, q_d'] at fast state
    ``yx`` and time ``t`` into w.v, w.z1, w.z2, w.net.zz."""
    n = w.n
    for j in range(n):
        w.v[j] = observer_estimate(yx[3 * n + j], w.rho[j]) if w.observer else yx[n + j]
    errors_and_z(t, yx[:n], w.v, w.law, w.net.zz, w.z1, w.z2)


@njit(cache=True, inline="always")
def _phi(w, phi, F):
    rbf_phi(w.net.zz, w.net, phi, F)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def ros_jacobian(w, t):
    """The controller's part of the Jacobian at ``(t, yf)`` (the step's start): BV[0] (phi
    there), the derivative rows BV[6 + c] = dphi/dxi_{cols[c]}, their products TU and Gram
    entries GB, the torque ``tau`` (for the plant's derivatives), DT, DSX, SJ and ZX."""
    n, yf = w.n, w.yf
    m = yf.shape[0]
    nc = w.cols.shape[0]
    _errors(w, t, yf)
    _phi(w, w.BV[0], w.FS[0])
    _stage_products(w, 0, STAGES)
    seg, u, hold = ref_segment(w.law, t)
    d = w.net.inputs.shape[0]
    z1, z2, zs = w.z1, w.z2, w.net.zs
    # d(network input)/dxi along the active columns
    for k in range(d):
        s = w.net.inputs[k]
        blk = s // n
        j = s - blk * n
        qd, dqd, ddqd = ref_at(w.law, t, j, seg, u, hold)
        ka = w.law.K[j] * da_over_k(z1[j])
        vcol = 3 * n + j if w.observer else n + j
        vsc = 1.0 / w.rho[j] if w.observer else 1.0
        for c in range(nc):
            col = w.cols[c]
            g = 0.0
            if blk == 0:
                g = 1.0 if col == j else 0.0
            elif blk == 1:
                g = vsc if col == vcol else 0.0
            elif blk == 2:
                g = 1.0 if col == j else (-dqd if col == m else 0.0)
            elif blk == 3:
                if col == j:
                    g = ka
                elif col == vcol:
                    g = vsc
                elif col == m:
                    g = -(ddqd + ka * dqd)
            elif blk == 4:
                g = dqd if col == m else 0.0
            else:
                g = ddqd if col == m else 0.0
            w.ZX[k, c] = g * w.net.inv_scale[k]
    # dphi/dxi_c = phi (w_c - [normalize] phi . w_c), w_c,l = -2 / eta_l^2 sum_k (zs_k - c_lk) ZX[k, c]
    phi = w.BV[0]
    if w.net.grid:
        # w_c is the Kronecker sum of the rows EK[k] ZX[k, c]: the rows stay implicit, their
        # products come from the factors (GC, MU) and from the marginals of theta_j * phi
        L = w.net.levels.shape[1]
        inv = w.net.inv_eta2[0]
        for k in range(d):
            for ii in range(L):
                w.EK[k, ii] = -2.0 * inv * (zs[k] - w.net.levels[k, ii])
        sums = np.empty(d)
        for k in range(d):
            sk = 0.0
            for ii in range(L):
                sk += w.FS[0, k, ii]
            sums[k] = sk
        for c in range(nc):
            mean = 0.0
            for k in range(d):
                tot_k = 1.0
                for k2 in range(d):
                    if k2 != k:
                        tot_k *= sums[k2]
                se = 0.0
                for ii in range(L):
                    w.GC[c, k, ii] = w.FS[0, k, ii] * w.EK[k, ii] * w.ZX[k, c]
                    se += w.GC[c, k, ii]
                mean += se * tot_k
            w.MU[c] = mean if w.net.normalize else 0.0
        marg = np.empty((d, L))
        for j in range(n):
            _marginals(w.TH[j], phi, d, L, w.net.work, marg)
            for c in range(nc):
                acc = 0.0
                for k in range(d):
                    r = 0.0
                    for ii in range(L):
                        r += w.EK[k, ii] * marg[k, ii]
                    acc += w.ZX[k, c] * r
                w.TU[STAGES + c, j] = acc - w.MU[c] * w.TU[0, j]
    else:
        for c in range(nc):
            row = w.BV[STAGES + c]
            _direct_row(row, zs, w.net.centres, w.net.inv_eta2, w.ZX[:, c])
            _times(row, phi, _dot(phi, row) if w.net.normalize else 0.0)
        _row_dots(w.TH, w.BV, w.TU, STAGES, STAGES + nc)
    _derivative_gram(w)
    # torque and its partials
    for j in range(n):
        for c in range(m + 2):
            w.DT[j, c] = 0.0
            w.DSX[j, c] = 0.0
    for j in range(n):
        qd, dqd, ddqd = ref_at(w.law, t, j, seg, u, hold)
        psi = w.TU[0, j]
        w.tau[j] = nn_torque(
            z1[j],
            z2[j],
            w.law.K0[j],
            w.law.Z1S[j],
            w.law.K1[j],
            w.law.mu_plus[j],
            w.law.mu_minus[j],
            psi,
            w.law.feedback[j],
        )
        p_in = network_psi(psi, z2[j], w.law.feedback[j])  # what the bounded term receives
        bnd = w.law.mu_plus[j] if p_in >= 0.0 else w.law.mu_minus[j]
        t_psi = sech2(p_in / bnd)
        t_z1 = -w.law.K0[j] / w.law.Z1S[j] * sech2(z1[j] / w.law.Z1S[j])
        t_z2 = -w.law.K1[j] * sech2(z2[j]) - w.law.feedback[j] * t_psi
        ka = w.law.K[j] * da_over_k(z1[j])
        vcol = 3 * n + j if w.observer else n + j
        vsc = 1.0 / w.rho[j] if w.observer else 1.0
        # z1_j: q_j (1), t (-dqd); z2_j: q_j (ka), v_j (vsc), t (-(ddqd + ka dqd))
        dz2_t = -(ddqd + ka * dqd)
        w.DT[j, j] += t_z1 + t_z2 * ka
        w.DT[j, vcol] += t_z2 * vsc
        w.DT[j, m] += -t_z1 * dqd + t_z2 * dz2_t
        for c in range(nc):
            w.DT[j, w.cols[c]] += t_psi * w.TU[STAGES + c, j]
        w.DT[j, m + 1] = t_psi
        sj = law_signal(z2[j], w.law.tanh_law)
        sc = sech2(z2[j]) if w.law.tanh_law else 1.0  # d(signal)/dz2
        w.SJ[j] = sj
        w.DSX[j, j] = sc * ka
        w.DSX[j, vcol] = sc * vsc
        w.DSX[j, m] = sc * dz2_t


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _row_dots(TH, BV, TU, b0, b1):
    """TU[b, j] = TH[j] . BV[b] for b0 <= b < b1 (plain arrays: the loops vectorise)."""
    n, ell = TH.shape
    for b in range(b0, b1):
        vb = BV[b]
        for j in range(n):
            th = TH[j]
            acc = 0.0
            for l in range(ell):
                acc += th[l] * vb[l]
            TU[b, j] = acc


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _combine_row(row, BV, ct, coef, nrows, eff, with_eff):
    """row = ct row + sum_{b < nrows} coef[b] BV[b] (+ eff); returns ||row||^2."""
    ell = row.shape[0]
    for l in range(ell):
        row[l] *= ct
    if with_eff:
        for l in range(ell):
            row[l] += eff[l]
    for b in range(nrows):
        c = coef[b]
        if c != 0.0:
            vb = BV[b]
            for l in range(ell):
                row[l] += c * vb[l]
    acc = 0.0
    for l in range(ell):
        acc += row[l] * row[l]
    return acc


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _kron_sum_small(out, tab, k0, k1, L):
    """out[:L^(k1-k0)] = the Kronecker sum of rows k0..k1-1 of ``tab``; returns its length."""
    size = 1
    out[0] = 0.0
    for k in range(k0, k1):
        for jj in range(size - 1, -1, -1):
            base = out[jj]
            for ii in range(L):
                out[jj * L + ii] = base + tab[k, ii]
        size *= L
    return size


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _kron_sum_row(row, tab, d, L, start):
    """row[:L^d] = start + the Kronecker sum of the rows of ``tab`` (d x L), in
    itertools.product order (the last index fastest): the outer sum of the sums of the two
    halves, so that the last, largest pass has a long contiguous inner loop."""
    h = d // 2
    a = np.empty(L**h)
    b = np.empty(L ** (d - h))
    na = _kron_sum_small(a, tab, 0, h, L)
    nb = _kron_sum_small(b, tab, h, d, L)
    for j in range(na):
        base = a[j] + start
        off = j * nb
        for i in range(nb):
            row[off + i] = base + b[i]


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _marginals(th, phi, d, L, buf, marg):
    """marg[k, i] = sum of th * phi over the grid nodes whose k-th level is i (itertools.product
    order): the row and column sums of th * phi as an (L^h, L^(d-h)) matrix, then the small
    marginals of each half. ``buf``: at least L^h + L^(d-h) entries."""
    h = d // 2
    na = L**h
    nb = L ** (d - h)
    r = buf[:na]
    cs = buf[na : na + nb]
    for b in range(nb):
        cs[b] = 0.0
    for a in range(na):
        acc = 0.0
        off = a * nb
        for b in range(nb):
            x = th[off + b] * phi[off + b]
            acc += x
            cs[b] += x
        r[a] = acc
    for k in range(d):
        for i in range(L):
            marg[k, i] = 0.0
    for a in range(na):
        rem = a
        for k in range(h - 1, -1, -1):
            marg[k, rem % L] += r[a]
            rem //= L
    for b in range(nb):
        rem = b
        for k in range(d - 1, h - 1, -1):
            marg[k, rem % L] += cs[b]
            rem //= L


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _direct_row(row, zs, centres, inv_eta2, zx):
    """row[l] = -2 / eta_l^2 sum_k (zs_k - c_lk) zx[k] (0 where the width is infinite)."""
    ell, d = centres.shape
    for l in range(ell):
        acc = 0.0
        for k in range(d):
            acc += (zs[k] - centres[l, k]) * zx[k]
        row[l] = -2.0 * inv_eta2[l] * acc if inv_eta2[l] != 0.0 else 0.0


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _times(row, phi, shift):
    """row = phi (row - shift)."""
    for l in range(row.shape[0]):
        row[l] = phi[l] * (row[l] - shift)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _derivative_gram(w):
    """GB between phi_0 and the derivative rows, and among the derivative rows."""
    nc = w.cols.shape[0]
    if not w.net.grid:
        for c in range(nc):
            b = STAGES + c
            w.GB[0, b] = _dot(w.BV[0], w.BV[b])
            w.GB[b, 0] = w.GB[0, b]
            for c2 in range(c + 1):
                b2 = STAGES + c2
                w.GB[b, b2] = _dot(w.BV[b], w.BV[b2])
                w.GB[b2, b] = w.GB[b, b2]
        return
    d = w.FS.shape[1]
    F0 = w.FS[0]
    a = np.empty(d)
    for k in range(d):
        a[k] = _dot(F0[k], F0[k])
    p0 = 1.0
    for k in range(d):
        p0 *= a[k]
    ua = np.empty((nc, d))  # GC[c, k] . F0[k]
    for c in range(nc):
        for k in range(d):
            ua[c, k] = _dot(w.GC[c, k], F0[k])
    ap = np.empty(nc)  # A_c . phi_0
    for c in range(nc):
        acc = 0.0
        for k in range(d):
            term = ua[c, k]
            for k2 in range(d):
                if k2 != k:
                    term *= a[k2]
            acc += term
        ap[c] = acc
    safe = True
    for k in range(d):
        safe = safe and a[k] > 1e-150  # a_k^2 stays a normal number
    for c in range(nc):
        b = STAGES + c
        w.GB[0, b] = ap[c] - w.MU[c] * p0
        w.GB[b, 0] = w.GB[0, b]
        for c2 in range(c + 1):
            b2 = STAGES + c2
            if safe:
                # prod_{k'' != k} a = p0 / a_k, prod_{k'' != k, k'} a = p0 / (a_k a_k')
                s1 = 0.0
                s2 = 0.0
                s3 = 0.0
                s4 = 0.0
                for k in range(d):
                    s1 += _dot(w.GC[c, k], w.GC[c2, k]) / a[k]
                    s2 += ua[c, k] / a[k]
                    s3 += ua[c2, k] / a[k]
                    s4 += ua[c, k] * ua[c2, k] / (a[k] * a[k])
                acc = p0 * (s1 + s2 * s3 - s4)
            else:
                acc = 0.0
                for k in range(d):
                    for k2 in range(d):
                        if k == k2:
                            term = _dot(w.GC[c, k], w.GC[c2, k])
                        else:
                            term = ua[c, k] * ua[c2, k2]
                        for k3 in range(d):
                            if k3 != k and k3 != k2:
                                term *= a[k3]
                        acc += term
            val = acc - w.MU[c2] * ap[c] - w.MU[c] * ap[c2] + w.MU[c] * w.MU[c2] * p0
            w.GB[b, b2] = val
            w.GB[b2, b] = val


@njit(cache=True, fastmath=_FM, error_model="numpy")
def ros_prepare(w, t, h, ddq, dq_dq, dq_dv, minv):
    """Assemble and factor the Schur matrix for step ``h`` from ``(t, yf)``, solve stage 0 and
    compute stage 1's point (its torque into ``w.tau``, for the plant). ``ddq``, ``dq_dq``,
    ``dq_dv``, ``minv``: Pinocchio's q'', ABA derivatives and M^-1 at the start. Returns False
    when the matrix is singular."""
    n, JS = w.n, w.JS
    m = w.yf.shape[0]
    nc = w.cols.shape[0]
    hg = 1.0 / (h * GAMMA)
    for r in range(m):
        for c in range(m):
            JS[r, c] = 0.0
        w.FTX[r] = 0.0
    for j in range(n):
        JS[j, n + j] = 1.0
    for r in range(n):
        for c in range(n):
            JS[n + r, c] = dq_dq[r, c]
            JS[n + r, n + c] = dq_dv[r, c] - minv[r, c] * w.fric[c]
        for c in range(m):
            acc = 0.0
            for j in range(n):
                acc += minv[r, j] * w.DT[j, c]
            JS[n + r, c] += acc
        acc = 0.0
        for j in range(n):
            acc += minv[r, j] * w.DT[j, m]
        w.FTX[n + r] = acc
    if w.observer:
        for j in range(n):
            inv = 1.0 / w.rho[j]
            JS[2 * n + j, 3 * n + j] = inv
            JS[3 * n + j, j] = inv
            JS[3 * n + j, 2 * n + j] = -inv
            JS[3 * n + j, 3 * n + j] = -w.lambda1 * inv
    for j in range(n):
        for r in range(m):
            w.BJ[r, j] = 0.0
        for r in range(n):
            w.BJ[n + r, j] = minv[r, j] * w.DT[j, m + 1]
    # JS = hg I - J_xx + sum_j b_j gamma_j (p0 ds_j/dx + s_j phi_0^T dphi/dx) / (hg + gamma_j varsigma)
    for r in range(m):
        for c in range(m):
            JS[r, c] = -JS[r, c]
        JS[r, r] += hg
    p0 = w.GB[0, 0]
    for j in range(n):
        gam = w.law.gamma[j]
        dj = hg + gam * w.law.varsigma
        for c in range(m):
            coef = p0 * w.DSX[j, c]
            for cc in range(nc):
                if w.cols[cc] == c:
                    coef += w.SJ[j] * w.GB[0, STAGES + cc]
            if coef != 0.0:
                f = gam * coef / dj
                for r in range(m):
                    JS[r, c] += w.BJ[r, j] * f
    if not lu_factor(JS, w.piv):
        return False
    for j in range(n):
        w.AT[0, j] = 1.0
        w.S2[0, j] = w.SJ[j]
        for b in range(w.BT.shape[1]):
            w.BT[0, b, j] = 0.0
    for p in range(m):
        w.YS[0, p] = w.yf[p]
    _solve_stage(w, 0, h, ddq)
    _stage_point(w, 1, t + ALPHA[1] * h)
    return True


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _stage_point(w, i, ti):
    """Stage ``i``'s point ``Y_i = y_n + sum_k A[i, k] u_k`` (fast part into YS[i], the weights'
    coefficients into AT[i], BT[i]), its activations and products, psi and the torque."""
    n = w.n
    m = w.yf.shape[0]
    nb = w.BT.shape[1]
    ys = w.YS[i]
    for p in range(m):
        acc = 0.0
        for k in range(i):
            acc += A[i, k] * w.UX[k, p]
        ys[p] = w.yf[p] + acc
    for j in range(n):
        at = 1.0
        for k in range(i):
            at += A[i, k] * w.WT[k, j]
        w.AT[i, j] = at
        for b in range(nb):
            acc = 0.0
            for k in range(i):
                acc += A[i, k] * w.W[k, b, j]
            w.BT[i, b, j] = acc
    _errors(w, ti, ys)
    _phi(w, w.BV[i], w.FS[i])
    _stage_products(w, i, nb)
    for j in range(n):
        psi = w.AT[i, j] * w.TU[i, j]
        for b in range(nb):
            if w.BT[i, b, j] != 0.0:
                psi += w.BT[i, b, j] * w.GB[b, i]
        w.tau[j] = nn_torque(
            w.z1[j],
            w.z2[j],
            w.law.K0[j],
            w.law.Z1S[j],
            w.law.K1[j],
            w.law.mu_plus[j],
            w.law.mu_minus[j],
            psi,
            w.law.feedback[j],
        )
        w.S2[i, j] = law_signal(w.z2[j], w.law.tanh_law)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _solve_stage(w, i, h, ddq):
    """Stage ``i``'s increment u_i from F(Y_i) (the plant's q'' there: ``ddq``): the right-hand
    side ``F + sum_k C[i, k] / h u_k + h DT[i] f_t``, the Schur solve for the fast part, and the
    weights' part in coefficients (WT: on theta_n, W: on the basis rows)."""
    n, ys, rhs = w.n, w.YS[i], w.rhs
    m = ys.shape[0]
    nc = w.cols.shape[0]
    nb = w.BT.shape[1]
    tcol = -1
    for c in range(nc):
        if w.cols[c] == m:
            tcol = STAGES + c
    hd = h * DT[i]
    for j in range(n):
        rhs[j] = ys[n + j]
        rhs[n + j] = ddq[j]
        if w.observer:
            rhs[2 * n + j], rhs[3 * n + j] = observer_rate(ys[2 * n + j], ys[3 * n + j], ys[j], w.lambda1, w.rho[j])
    for p in range(m):
        acc = 0.0
        for k in range(i):
            acc += C[i, k] * w.UX[k, p]
        rhs[p] += hd * w.FTX[p] + acc / h
    hg = 1.0 / (h * GAMMA)
    W, WT = w.W, w.WT
    for j in range(n):
        gam, vs = w.law.gamma[j], w.law.varsigma
        # eq. (32) at the stage point theta_i = AT theta_n + sum_b BT[b] BV[b] (phi_i = BV[i]), in
        # coefficients, plus the method's sum_k C[i, k] / h u_k
        rt = law_rate(w.AT[i, j], 0.0, 0.0, gam, vs)
        for k in range(i):
            rt += C[i, k] * WT[k, j] / h
        WT[i, j] = rt
        for b in range(nb):
            rb = law_rate(w.BT[i, b, j], 1.0 if b == i else 0.0, w.S2[i, j], gam, vs)
            for k in range(i):
                rb += C[i, k] * W[k, b, j] / h
            W[i, b, j] = rb
        if hd != 0.0:
            W[i, 0, j] += hd * (-gam * w.DSX[j, m])
            if tcol >= 0:
                W[i, tcol, j] += hd * (-gam * w.SJ[j])
        pr = WT[i, j] * w.TU[0, j]
        for b in range(nb):
            if W[i, b, j] != 0.0:
                pr += W[i, b, j] * w.GB[b, 0]
        dj = hg + gam * w.law.varsigma
        for p in range(m):
            rhs[p] += w.BJ[p, j] * pr / dj
    lu_solve(w.JS, w.piv, rhs)
    ux = w.UX[i]
    for p in range(m):
        ux[p] = rhs[p]
    for j in range(n):
        gam = w.law.gamma[j]
        inv = 1.0 / (hg + gam * w.law.varsigma)
        WT[i, j] *= inv
        for b in range(nb):
            W[i, b, j] *= inv
        dsu = 0.0
        for c in range(m):
            dsu += w.DSX[j, c] * ux[c]
        W[i, 0, j] -= gam * dsu * inv
        for c in range(nc):
            col = w.cols[c]
            if col < m:
                W[i, STAGES + c, j] -= gam * w.SJ[j] * ux[col] * inv


@njit(cache=True, fastmath=_FM, error_model="numpy")
def ros_stage(w, i, t, h, ddq):
    """Finish stage ``i`` (1 to 5) from the plant's q'' at its point (``ddq``), then compute
    stage i+1's point and torque (for i < 5)."""
    _solve_stage(w, i, h, ddq)
    if i + 1 < STAGES:
        _stage_point(w, i + 1, t + ALPHA[i + 1] * h)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _theta_sq(w, j, ct, cb):
    """||ct theta_n,j + sum_b cb[b] BV[b]||^2 from the products."""
    nb = cb.shape[0]
    sq = ct * ct * w.TN[j]
    for b in range(nb):
        if cb[b] != 0.0:
            sq += 2.0 * ct * cb[b] * w.TU[b, j]
            for b2 in range(nb):
                sq += cb[b] * cb[b2] * w.GB[b, b2]
    return max(sq, 0.0)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _new_coefficients(w, j, om, cb):
    """Coefficients of ``theta_n,j + sum_k om[k] u_k``: returns the one on theta_n,j, the basis
    rows' into ``cb``."""
    nb = cb.shape[0]
    ct = 1.0
    for k in range(STAGES):
        ct += om[k] * w.WT[k, j]
    for b in range(nb):
        acc = 0.0
        for k in range(STAGES):
            acc += om[k] * w.W[k, b, j]
        cb[b] = acc
    return ct


@njit(cache=True, fastmath=_FM, error_model="numpy")
def ros_error(w, rtol, atol):
    """Error of the step (the last increment u_5): the larger of the RMS scaled error of the fast
    states (each by atol + rtol max(|y_n|, |y_n+1|), as scipy scales it) and that of the weights
    (each joint's by atol + rtol times the larger RMS weight of theta_n and theta_n+1). Taken
    over all states at once, as scipy does, the n l weights would outvote the m fast states and
    let q's error grow by sqrt(n l / m). The new fast state goes to ``ynew``."""
    yf, n = w.yf, w.n
    m = yf.shape[0]
    ell = w.TH.shape[1]
    cb = w.cb
    s = 0.0
    sw = 0.0
    for p in range(m):
        acc = yf[p]
        for k in range(STAGES):
            acc += M[k] * w.UX[k, p]
        w.ynew[p] = acc
        r = w.UX[5, p] / (atol + rtol * max(abs(yf[p]), abs(acc)))
        s += r * r
    for j in range(n):
        for b in range(cb.shape[0]):
            cb[b] = w.W[5, b, j]
        err = _theta_sq(w, j, w.WT[5, j], cb)
        ct = _new_coefficients(w, j, M, cb)
        new = _theta_sq(w, j, ct, cb)
        sc = atol + rtol * math.sqrt(max(w.TN[j], new) / ell)
        sw += err / (sc * sc)
    return math.sqrt(max(s / m, sw / (n * ell)))


@njit(cache=True, fastmath=_FM, error_model="numpy")
def ros_accept(w):
    """theta_n+1 = theta_n + sum_k M_k u_k formed in place (and ||theta||^2 into TN); the fast
    state becomes ``ynew``."""
    cb = w.cb
    nb = cb.shape[0]
    for p in range(w.yf.shape[0]):
        w.yf[p] = w.ynew[p]
    n = w.n
    coef = np.empty((n, nb))
    cts = np.empty(n)
    for j in range(n):
        cts[j] = _new_coefficients(w, j, M, cb)
        for b in range(nb):
            coef[j, b] = cb[b]
    if not w.net.grid:
        for j in range(n):
            w.TN[j] = _combine_row(w.TH[j], w.BV, cts[j], coef[j], nb, w.phi_x, False)
        return
    # the derivative rows' part: phi_0 (Kronecker sum of sum_c coef_c EK ZX[:, c] - sum_c coef_c MU_c)
    nc = w.cols.shape[0]
    d, L = w.EK.shape
    tab = np.empty((d, L))
    eff = w.phi_x  # scratch of length l
    for j in range(n):
        mu = 0.0
        for k in range(d):
            for ii in range(L):
                tab[k, ii] = 0.0
        for c in range(nc):
            cc = coef[j, STAGES + c]
            if cc != 0.0:
                mu += cc * w.MU[c]
                for k in range(d):
                    z = cc * w.ZX[k, c]
                    for ii in range(L):
                        tab[k, ii] += z * w.EK[k, ii]
        _kron_sum_row(eff, tab, d, L, -mu)
        _times(eff, w.BV[0], 0.0)
        w.TN[j] = _combine_row(w.TH[j], w.BV, cts[j], coef[j], STAGES, eff, True)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def ros_record(w, k, t, s, cols):
    """Outputs at ``t = t_n + s h`` by the dense output of the step just computed (``s`` < 0: at
    the step's start, ``t_n``), written into row ``k`` of the recorder's arrays ``cols``
    (bundles.Columns)."""
    n = w.n
    m = w.yf.shape[0]
    cb = w.cb
    nb = cb.shape[0]
    om = np.zeros(STAGES)
    if s >= 0.0:
        for q in range(STAGES):
            om[q] = s * M[q] + s * (1.0 - s) * (D2[q] + s * D3[q])
    yx = w.yx
    for p in range(m):
        acc = w.yf[p]
        for q in range(STAGES):
            acc += om[q] * w.UX[q, p]
        yx[p] = acc
    _errors(w, t, yx)
    phi = w.phi_x
    _phi(w, phi, w.FS[STAGES])
    prod = np.empty(nb)
    if w.net.grid:
        _grid_products(w, w.FS[STAGES], prod, STAGES)
    else:
        for b in range(nb):
            prod[b] = _dot(w.BV[b], phi)
    norms = np.empty(n)
    for j in range(n):
        ct = _new_coefficients(w, j, om, cb)
        psi = ct * _dot(w.TH[j], phi)
        for b in range(nb):
            if cb[b] != 0.0:
                psi += cb[b] * prod[b]
        norms[j] = math.sqrt(_theta_sq(w, j, ct, cb))
        w.tau[j] = nn_torque(
            w.z1[j],
            w.z2[j],
            w.law.K0[j],
            w.law.Z1S[j],
            w.law.K1[j],
            w.law.mu_plus[j],
            w.law.mu_minus[j],
            psi,
            w.law.feedback[j],
        )
    record_row(cols, k, t, w.law, w.observer, yx, w.z1, w.z2, w.tau, w.v, norms)


# --- RODAS4 on a small dense system (the model-based closed loop) -------------------------


@njit(cache=True, error_model="numpy")
def gen_prepare(J, h, E, piv):
    """E = I / (h gamma) - J, LU-factorised in place. Returns False when singular."""
    m = J.shape[0]
    hg = 1.0 / (h * GAMMA)
    for r in range(m):
        for c in range(m):
            E[r, c] = -J[r, c]
        E[r, r] += hg
    return lu_factor(E, piv)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def gen_stage(i, h, y, f, ft, E, piv, U, point):
    """Stage ``i``'s increment from F(Y_i) = ``f``: U[i] solves (I / (h gamma) - J) u =
    f + sum_k C[i, k] / h U[k] + h DT[i] f_t; then stage i+1's point into ``point`` (for i < 5;
    after stage 5, the new state y + sum M_k U[k])."""
    m = y.shape[0]
    u = U[i]
    for p in range(m):
        acc = 0.0
        for k in range(i):
            acc += C[i, k] * U[k, p]
        u[p] = f[p] + acc / h + h * DT[i] * ft[p]
    lu_solve(E, piv, u)
    for p in range(m):
        acc = y[p]
        if i + 1 < STAGES:
            for k in range(i + 1):
                acc += A[i + 1, k] * U[k, p]
        else:
            for k in range(STAGES):
                acc += M[k] * U[k, p]
        point[p] = acc


@njit(cache=True, fastmath=_FM, error_model="numpy")
def gen_error(y, ynew, U, rtol, atol):
    """RMS of the last increment scaled by atol + rtol max(|y_n|, |y_n+1|)."""
    s = 0.0
    m = y.shape[0]
    for p in range(m):
        r = U[5, p] / (atol + rtol * max(abs(y[p]), abs(ynew[p])))
        s += r * r
    return math.sqrt(s / m)


@njit(cache=True, fastmath=_FM)
def gen_dense(y, U, s, out):
    """RODAS4's dense output at t_n + s h into ``out``."""
    m = y.shape[0]
    for p in range(m):
        acc = y[p]
        for k in range(STAGES):
            acc += (s * M[k] + s * (1.0 - s) * (D2[k] + s * D3[k])) * U[k, p]
        out[p] = acc
