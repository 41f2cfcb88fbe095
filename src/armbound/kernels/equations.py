"""The method's equations, each written once, as scalar compiled functions.

Every other place that evaluates one of them calls the function here: the compiled loops of the
fast and implicit engines and of the sampled controller (:mod:`.loop`, :mod:`.rosenbrock`), and
the NumPy-facing controllers of :mod:`armbound.control` (through :mod:`.arrays`, which maps them
over arrays). The tests check them against closed forms and independent arithmetic, not against
a second implementation.

The functions are inlined into their callers (``inline="always"``), so calling one costs nothing
in a compiled loop.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .constants import SERIES_THRESHOLD

_LOG2 = math.log(2.0)


# --- the virtual control, eq. (16)-(18) --------------------------------------------------------


@njit(cache=True, inline="always")
def logcosh(z):
    """``ln cosh z`` without overflow and without cancellation near 0: ``log1p(2 sinh^2(z/2))``
    for ``|z| < 1`` (``cosh z - 1 = 2 sinh^2(z/2)``), else ``|z| + log1p(e^{-2|z|}) - ln 2``."""
    a = abs(z)
    if a < 1.0:
        s = math.sinh(0.5 * z)
        return math.log1p(2.0 * s * s)
    return a + math.log1p(math.exp(-2.0 * a)) - _LOG2


@njit(cache=True, inline="always")
def sech2(z):
    """``1 - tanh^2 z = 4 e^{-2|z|} / (1 + e^{-2|z|})^2``, without overflow."""
    e = math.exp(-2.0 * abs(z))
    return 4.0 * e / ((1.0 + e) * (1.0 + e))


@njit(cache=True, inline="always")
def a_over_k(z):
    """``A_i / k_i = ln(cosh z) / tanh z`` (eq. 18), finite for every finite ``z``: the Taylor
    series ``z/2 + z^3/12 - z^5/60`` below :data:`SERIES_THRESHOLD` (the removable singularity at
    0), the closed form elsewhere."""
    if abs(z) < SERIES_THRESHOLD:
        z2 = z * z
        return z * (0.5 + z2 * (1.0 / 12.0 - z2 / 60.0))
    return logcosh(z) / math.tanh(z)


@njit(cache=True, inline="always")
def da_over_k(z):
    """``(dA_i/dz) / k_i = 1 - ln(cosh z) sech^2 z / tanh^2 z``; series ``1/2 + z^2/4 - z^4/12``
    near 0, where it equals 1/2. Tends to 1 for large ``|z|``."""
    if abs(z) < SERIES_THRESHOLD:
        z2 = z * z
        return 0.5 + z2 * (0.25 - z2 / 12.0)
    t = math.tanh(z)
    return 1.0 - logcosh(z) * sech2(z) / (t * t)


@njit(cache=True, inline="always")
def virtual_control(z1, dqd, k):
    """``alpha = x_d' - A(z1)`` (eq. 17-18) [rad/s] or [m/s]."""
    return dqd - k * a_over_k(z1)


@njit(cache=True, inline="always")
def virtual_control_rate(z1, dq, dqd, ddqd, k):
    """``alpha' = -dA/dz1 (x2 - x_d') + x_d''`` along the true velocity ``dq``."""
    return -k * da_over_k(z1) * (dq - dqd) + ddqd


# --- the bounded torque, eq. (23) and (30) ----------------------------------------------------


@njit(cache=True, inline="always")
def budget_term(psi, mu_plus, mu_minus):
    """``B tanh(psi / B)`` with ``B = mu^+`` for ``psi >= 0`` else ``mu^-``: inside
    ``(mu^-, mu^+)`` for every finite ``psi``, continuous at 0 [N m] or [N]."""
    b = mu_plus if psi >= 0.0 else mu_minus
    return b * math.tanh(psi / b)


@njit(cache=True, inline="always")
def model_term(f, mu_plus, mu_minus):
    """The model-based compensation of eq. (23): the model's ``f = G + C alpha + M alpha'``
    clipped into ``[mu^-, mu^+]``, which equals the paper's ``B tanh(B^-1 B arctanh(f / B))``
    where that is defined and saturates where the model asks for more than the budget."""
    return min(max(f, mu_minus), mu_plus)


@njit(cache=True, inline="always")
def bounded_torque(z1, z2, k0, s0, k1, term):
    """``-k0 tanh(z1 / s0) - k1 tanh z2 + term`` (the paper's k0 = s0 = 1), summed in the order the
    bounds of Remark 1 are, so that rounding (monotone) cannot push it past ``mu_c^+-`` [N m] or
    [N]."""
    return (-k0 * math.tanh(z1 / s0) - k1 * math.tanh(z2)) + term


@njit(cache=True, inline="always")
def network_psi(psi, z2, kf):
    """What the bounded term B tanh(. / B) receives: the network's ``psi = theta^T phi`` less the
    feedback ``kf z2`` inside the same term (``kf = 0``: the paper's psi_hat) [N m] or [N]."""
    return psi - kf * z2


@njit(cache=True, inline="always")
def nn_torque(z1, z2, k0, s0, k1, mu_plus, mu_minus, psi, kf):
    """Eq. (30) (and (43) with the estimated z2): the bounded torque with the network's ``psi``
    and the feedback ``kf`` [N m s/rad] inside its bounded term (:func:`network_psi`)."""
    return bounded_torque(z1, z2, k0, s0, k1, budget_term(network_psi(psi, z2, kf), mu_plus, mu_minus))


# --- the adaptation law, eq. (32) --------------------------------------------------------------


@njit(cache=True, inline="always")
def law_signal(z2, tanh_law):
    """What the law integrates: ``z2`` (the paper), or ``tanh z2`` with ``tanh_law``."""
    return math.tanh(z2) if tanh_law else z2


@njit(cache=True, inline="always")
def law_rate(theta, phi, signal, gamma, varsigma):
    """``theta_ij' = -gamma_i (phi_j s_i + varsigma theta_ij)`` (eq. 32), one weight."""
    return -gamma * (phi * signal + varsigma * theta)


@njit(cache=True, inline="always")
def law_hold(gamma, varsigma, dt):
    """``(decay, gain)`` of eq. (32) over ``dt`` [s] with phi and the signal held:
    ``theta(t + dt) = decay theta(t) - gain phi s``, ``decay = e^{-gamma varsigma dt}``,
    ``gain = (1 - decay) / varsigma`` (``gamma dt`` as varsigma -> 0, by its series)."""
    gs = gamma * varsigma * dt
    if gs > 1e-12:
        return math.exp(-gs), gamma * (-math.expm1(-gs)) / (gamma * varsigma)
    return 1.0 - gs, gamma * dt * (1.0 - 0.5 * gs)


# --- the high-gain observer, eq. (41)-(42) -----------------------------------------------------


@njit(cache=True, inline="always")
def observer_rate(pi1, pi2, x1, lambda1, rho):
    """``(pi1', pi2')`` of ``rho pi1' = pi2``, ``rho pi2' = -lambda1 pi2 - pi1 + x1`` (eq. 41,
    the sign corrected), for the measured position ``x1``."""
    inv = 1.0 / rho
    return pi2 * inv, (x1 - pi1 - lambda1 * pi2) * inv


@njit(cache=True, inline="always")
def observer_estimate(pi2, rho):
    """``x2_hat = pi2 / rho`` (eq. 42) [rad/s] or [m/s]."""
    return pi2 / rho


# --- the reference ---------------------------------------------------------------------------


@njit(cache=True, inline="always")
def sinusoid(amplitude, omega, phase, offset, t):
    """``(q_d, q_d', q_d'')`` of ``a sin(w t + phase) + offset`` at ``t`` [s]."""
    arg = omega * t + phase
    s, c = math.sin(arg), math.cos(arg)
    return amplitude * s + offset, amplitude * omega * c, -amplitude * omega * omega * s


@njit(cache=True, inline="always")
def quintic(c, u, hold):
    """``(q_d, q_d', q_d'')`` of ``sum_p c[p] u^(5 - p)`` at local time ``u`` [s]; with ``hold``,
    at rest there (velocity and acceleration zero)."""
    q = ((((c[0] * u + c[1]) * u + c[2]) * u + c[3]) * u + c[4]) * u + c[5]
    if hold:
        return q, 0.0, 0.0
    dq = (((5.0 * c[0] * u + 4.0 * c[1]) * u + 3.0 * c[2]) * u + 2.0 * c[3]) * u + c[4]
    ddq = ((20.0 * c[0] * u + 12.0 * c[1]) * u + 6.0 * c[2]) * u + 2.0 * c[3]
    return q, dq, ddq


@njit(cache=True, inline="always")
def segment(t, knots, cycle):
    """``(segment, u, hold)`` of a piecewise reference at ``t`` [s]: the time wrapped into one
    cycle when ``cycle > 0`` [s], the segment holding it and the local time ``u`` [s] in it, and
    ``hold`` where a reference that does not repeat rests, before the first knot or after the last
    (``u`` then points at that end)."""
    m = knots.shape[0] - 1
    t0 = knots[0]
    tt = t
    if cycle > 0.0:
        # wrapped into [t0, t0 + cycle): a repeating reference never rests at its ends
        tt = t0 + (t - t0) - cycle * math.floor((t - t0) / cycle)
    elif tt <= t0:
        return 0, 0.0, True
    elif tt >= knots[m]:
        return m - 1, knots[m] - knots[m - 1], True
    seg = np.searchsorted(knots, tt, side="right") - 1
    seg = min(max(seg, 0), m - 1)
    return seg, tt - knots[seg], False
