"""Reference derivatives against finite differences; the high-gain observer against its closed form."""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from armbound.control.observer import HighGainObserver
from armbound.control.reference import Sinusoid, paper_reference


def test_paper_reference():
    """x_d = [0.5 sin t, 0.6 cos t, 0.7 sin t] and its derivatives, to 1e-15."""
    ref = paper_reference()
    for t in np.linspace(0, 20, 41):
        s = ref(t)
        np.testing.assert_allclose(s.q, [0.5 * np.sin(t), 0.6 * np.cos(t), 0.7 * np.sin(t)], atol=1e-15)
        np.testing.assert_allclose(s.dq, [0.5 * np.cos(t), -0.6 * np.sin(t), 0.7 * np.cos(t)], atol=1e-15)
        np.testing.assert_allclose(s.ddq, -s.q, atol=1e-15)


def test_sinusoid_derivatives_by_finite_differences():
    ref = Sinusoid(np.array([0.3, -1.2]), np.array([2.0, 0.5]), np.array([0.1, 1.0]), np.array([0.2, -0.4]))
    h = 1e-5
    for t in (0.0, 0.7, 3.3):
        s, sp, sm = ref(t), ref(t + h), ref(t - h)
        np.testing.assert_allclose(s.dq, (sp.q - sm.q) / (2 * h), atol=1e-9)
        np.testing.assert_allclose(s.ddq, (sp.dq - sm.dq) / (2 * h), atol=1e-9)


def test_observer_recovers_derivative():
    """For x1 = sin(w t), x2_hat tends to the steady state of x2_hat / x1 = s / (rho^2 s^2 +
    lambda1 rho s + 1), computed in closed form, and that is cos(w t) within O(rho w)."""
    obs = HighGainObserver(lambda1=1.0, rho=0.0007)
    w = 1.0

    def rhs(t, p):
        d1, d2 = obs.derivative(p[:1], p[1:], np.array([np.sin(w * t)]))
        return np.concatenate((d1, d2))

    t = np.linspace(0.5, 3.0, 200)  # transients (time constant ~ 2 rho) long gone at 0.5 s
    sol = solve_ivp(rhs, (0.0, 3.0), [0.0, 0.0], method="Radau", t_eval=t, rtol=1e-10, atol=1e-13)
    est = obs.estimate(sol.y[1])
    jw = 1j * w
    h = jw / (obs.rho**2 * jw**2 + obs.lambda1 * obs.rho * jw + 1.0)
    closed = np.abs(h) * np.sin(w * t + np.angle(h))
    np.testing.assert_allclose(est, closed, atol=1e-7)
    np.testing.assert_allclose(est, np.cos(w * t), atol=2 * obs.rho * w)


def test_observer_equation_written_out():
    """HighGainObserver.derivative and estimate (the compiled eq. 41-42 every engine uses) against
    the equation written out: rho pi1' = pi2, rho pi2' = -lambda1 pi2 - pi1 + x1, x2_hat = pi2 /
    rho, with one rho per joint (to 1e-15 relative)."""
    from armbound.control.observer import HighGainObserver

    rng = np.random.default_rng(3)
    rho = np.array([7e-4, 2e-3, 0.05])
    obs = HighGainObserver(1.3, rho)
    for _ in range(20):
        pi1, pi2, x1 = rng.normal(size=(3, 3)) * np.array([[1.0], [1e-3], [2.0]])
        d1, d2 = obs.derivative(pi1, pi2, x1)
        np.testing.assert_allclose(d1, pi2 / rho, rtol=1e-15)
        np.testing.assert_allclose(d2, (-1.3 * pi2 - pi1 + x1) / rho, rtol=1e-14, atol=1e-300)
        np.testing.assert_allclose(obs.estimate(pi2), pi2 / rho, rtol=1e-15)
    a, b = obs.matrices(3)
    np.testing.assert_allclose(a[:, 0, 1] * rho, 1.0, rtol=1e-15)
    np.testing.assert_allclose(a[:, 1, 0] * rho, -1.0, rtol=1e-15)
    np.testing.assert_allclose(a[:, 1, 1] * rho, -1.3, rtol=1e-15)
    np.testing.assert_array_equal(a[:, 0, 0], 0.0)
    np.testing.assert_allclose(b * rho[:, None], [[0.0, 1.0]] * 3, rtol=1e-15)
