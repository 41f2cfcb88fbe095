"""Test oracles: the direct forms of what the package computes another way, for the tests to
check the package against. Nothing in src/armbound uses them.

* :func:`phi_direct`: an RBF network's activations by their definition, the direct sum over
  nodes (the package's :meth:`armbound.control.rbf.RBFNetwork.phi` and the kernels' ``rbf_phi``
  use the tensor-grid factorisation on a grid).
* :func:`compensation`: the model-based controller's model term ``f = G + C alpha + M alpha'``
  formed in NumPy (the controller forms and clips it inside one compiled kernel).
* :func:`jacobian_matrix`: the implicit engine's closed-loop Jacobian as one dense matrix (the
  engine never forms it: it eliminates the weights' block by a Schur complement).
"""

from __future__ import annotations

import numpy as np

from armbound.kernels import rosenbrock as ros
from armbound.kernels.loop import backstep_errors


def phi_direct(net, z: np.ndarray) -> np.ndarray:
    """``phi(Z)`` of the network ``net`` (:class:`armbound.control.rbf.RBFNetwork`) by its
    definition, ``exp(-||zs - c_j||^2 / eta_j^2)`` summed over nodes in NumPy, divided by their
    sum when the network is normalised; ``zs`` is ``z`` scaled by the network's inputs."""
    z = net.scaled(z)
    d2 = np.sum((net.centres - z) ** 2, axis=1)
    out = np.exp(-d2 / net.eta2)
    return out / max(out.sum(), 1e-300) if net.normalize else out


def compensation(c, t: float, q: np.ndarray, dq: np.ndarray):
    """``(z1, z2, f)`` of the model-based controller ``c``
    (:class:`armbound.control.ModelBasedController`) at ``t`` [s], with the model term
    ``f = G + C alpha + M alpha'`` [N m] or [N] formed here with NumPy from the compiled errors:
    what its ``evaluate`` clips into the budgets (the tests check one against the other)."""
    n = c.n
    z1, z2, alpha, dalpha = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    qd, dqd, ddqd = (np.ascontiguousarray(a, dtype=float) for a in c.reference(t))
    q, dq = np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(dq, dtype=float)
    backstep_errors(q, dq, qd, dqd, ddqd, c.gains.K, z1, z2, alpha, dalpha)
    m = c.model
    f = m.gravity(q) + m.coriolis_matrix(q, dq) @ alpha + m.mass_matrix(q) @ dalpha
    return z1, z2, f


def _derivative_rows(st) -> np.ndarray:
    """dphi/dxi_c along the active columns at the step's start, ``(nc, l)``, of the stepper
    ``st`` (on a grid the kernels keep these rows implicit; this forms them)."""
    v = st.v
    nc = v["cols"].shape[0]
    if st.controller.network.grid_levels is None:  # type: ignore[union-attr]  # StateFeedbackNN refuses None
        return v["BV"][ros.STAGES : ros.STAGES + nc].copy()
    rows = np.empty((nc, st.ell))
    for c in range(nc):
        w = np.zeros(1)
        for k in range(v["EK"].shape[0]):
            w = (w[:, None] + v["EK"][k] * v["ZX"][k, c]).reshape(-1)
        rows[c] = v["BV"][0] * (w - v["MU"][c])
    return rows


def jacobian_matrix(st, t: float) -> tuple[np.ndarray, np.ndarray]:
    """``(J, f_t)`` of the closed loop of the RODAS4 stepper ``st``
    (:class:`armbound.sim.implicit.RosenbrockNN`) at ``(t, st.state())`` as dense arrays, in
    the order of its state (``[q, q', theta, (pi1, pi2)]``), assembled from the parts the
    kernels use (after ``st.jacobian(t)``). For small networks: the tests check it against
    central differences, and a RODAS4 step on it against the stepper's coefficient form."""
    st.jacobian(t)
    v, n, m, ell = st.v, st.n, st.m, st.ell
    cols, DT, DSX, SJ = v["cols"], v["DT"], v["DSX"], v["SJ"]
    net = st.controller.network
    assert net is not None  # StateFeedbackNN refuses None
    gam, vs = net.gamma, net.varsigma
    Jxx = np.zeros((m, m))
    Jxx[:n, n : 2 * n] = np.eye(n)
    Jxx[n : 2 * n, :n] = st.dq_dq
    Jxx[n : 2 * n, n : 2 * n] = st.dq_dv - st.minv * st.fric[None, :]
    Jxx[n : 2 * n, :] += st.minv @ DT[:, :m]
    if st.observer:  # pi' = A pi + B q, per joint, from the observer's own equation
        assert st.obs is not None
        a, b = st.obs.matrices(n)
        for r in range(2):
            Jxx[(2 + r) * n + np.arange(n), np.arange(n)] = b[:, r]
            for c in range(2):
                Jxx[(2 + r) * n + np.arange(n), (2 + c) * n + np.arange(n)] = a[:, r, c]
    phi = v["BV"][0]
    rows = _derivative_rows(st)
    phix = np.zeros((ell, m + 1))
    for c, col in enumerate(cols):
        phix[:, col] = rows[c]
    size = m + n * ell
    J = np.zeros((size, size))
    fast = np.r_[0 : 2 * n, 2 * n + n * ell : size] if st.observer else np.arange(2 * n)

    def th(j):
        return slice(2 * n + j * ell, 2 * n + (j + 1) * ell)

    J[np.ix_(fast, fast)] = Jxx
    ft = np.zeros(size)
    ft[n : 2 * n] = st.minv @ DT[:, m]
    for j in range(n):
        J[n : 2 * n, th(j)] = np.outer(st.minv[:, j] * DT[j, m + 1], phi)
        block = -gam[j] * (np.outer(phi, DSX[j, :m]) + SJ[j] * phix[:, :m])
        J[np.ix_(np.arange(2 * n + j * ell, 2 * n + (j + 1) * ell), fast)] = block
        J[th(j), th(j)] = -gam[j] * vs * np.eye(ell)
        ft[th(j)] = -gam[j] * (phi * DSX[j, m] + SJ[j] * phix[:, m])
    return J, ft
