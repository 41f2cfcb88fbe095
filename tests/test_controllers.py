"""The bounded structure: the guaranteed bounds hold for any input, by construction."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from oracles import compensation

from armbound.control import (
    BoundedGains,
    ModelBasedController,
    OutputFeedbackNN,
    StateFeedbackNN,
    budget_term,
)
from armbound.control.observer import HighGainObserver
from armbound.control.rbf import RBFNetwork
from armbound.control.reference import paper_reference

PAPER_GAINS = BoundedGains.make([100.0] * 3, [10.0] * 3, [1.0, 2.0, 2.0], [-2.0, -1.0, -2.0])


class CubicModel:
    """A model that asks for huge torques: M, C, G grow with |q|^3 (numpy only)."""

    def mass_matrix(self, q):
        return np.diag(1.0 + q**2) * (1 + np.abs(q[0]) ** 3)

    def coriolis_matrix(self, q, dq):
        return np.outer(dq, q)

    def gravity(self, q):
        return q**3


def controllers():
    ref = paper_reference()
    net = RBFNetwork.paper(3, np.array([100.0, 50.0, 100.0]), 1e-4)
    obs = HighGainObserver(1.0, 0.0007)
    # the tracking design's feedback k_f z2 inside the bounded term, up to 1e6 N m s/rad
    fed = dataclasses.replace(net, feedback=np.array([1e6, 40.0, 0.5]))
    return [
        ModelBasedController(PAPER_GAINS, ref, model=CubicModel()),
        StateFeedbackNN(PAPER_GAINS, ref, network=net),
        OutputFeedbackNN(PAPER_GAINS, ref, network=net, observer=obs),
        StateFeedbackNN(PAPER_GAINS, ref, network=fed),
        OutputFeedbackNN(PAPER_GAINS, ref, network=fed, observer=obs),
    ]


def test_bounds_are_58_to_60():
    """Remark 1 with the IV-A gains gives the published (58)-(60)."""
    np.testing.assert_array_equal(PAPER_GAINS.torque_lower, [-13.0, -12.0, -13.0])
    np.testing.assert_array_equal(PAPER_GAINS.torque_upper, [12.0, 13.0, 13.0])


def test_budgets_for_inverts_remark_1():
    """The budgets init and a file without mu derive from the efforts give back those efforts as
    the guaranteed bounds: Remark 1 inverted, then applied, for asymmetric bounds (to 1e-12)."""
    from armbound.control.base import budgets_for, torque_bounds

    k1 = np.array([10.0, 0.5, 120.0])
    lower, upper = np.array([-13.0, -2.0, -400.0]), np.array([12.0, 3.0, 150.0])
    mu_plus, mu_minus = budgets_for(k1, lower, upper)
    np.testing.assert_allclose(mu_plus, [1.0, 1.5, 29.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(mu_minus, [-2.0, -0.5, -279.0], rtol=0, atol=1e-12)
    lo, hi = torque_bounds(k1, mu_plus, mu_minus)
    np.testing.assert_allclose(lo, lower, rtol=1e-12)
    np.testing.assert_allclose(hi, upper, rtol=1e-12)


def test_budget_term_range():
    """B tanh(psi / B) is inside [mu^-, mu^+] for psi of any magnitude, and continuous at 0."""
    psi = np.concatenate([-np.logspace(300, -300, 601), [0.0], np.logspace(-300, 300, 601)])
    mp, mm = np.full_like(psi, 2.0), np.full_like(psi, -1.0)
    out = budget_term(psi, mp, mm)
    assert np.all(out <= 2.0) and np.all(out >= -1.0)
    assert np.all(np.diff(out) >= 0)  # monotone
    assert budget_term(np.array([1e-200]), np.array([2.0]), np.array([-1.0]))[0] == pytest.approx(1e-200)


@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e2, 1e4, 1e6])
def test_torque_within_bounds_for_random_and_extreme_inputs(scale):
    """500 random states per scale (|z| up to 1e6), random weights and observer states: every
    controller's torque stays inside [mu_c^-, mu_c^+] and is finite."""
    rng = np.random.default_rng(int(np.log10(scale) + 10))
    for c in controllers():
        for _ in range(100 if c.n_states > 100 else 500):
            t = rng.uniform(0, 100)
            q, dq = rng.normal(scale=scale, size=3), rng.normal(scale=scale, size=3)
            xc = rng.normal(scale=scale, size=c.n_states)
            tau = c.evaluate(t, q, dq if c.uses_velocity else None, xc).tau
            assert np.all(np.isfinite(tau))
            assert np.all(tau <= c.torque_upper), (c.kind, tau)
            assert np.all(tau >= c.torque_lower), (c.kind, tau)


class GravityModel:
    """f = G = ``g`` whatever the state: M tiny (1e-12 I, so that M alpha' < 1e-3 at the speeds
    below), no C."""

    def __init__(self, g: float):
        self.g = g

    def mass_matrix(self, q):
        return 1e-12 * np.eye(3)

    def coriolis_matrix(self, q, dq):
        return np.zeros((3, 3))

    def gravity(self, q):
        return np.full(3, self.g)


def corner_controllers(sign: float):
    """The three controllers with a compensation beyond the budget on the side ``sign``: the
    model's f = sign 1e4, or weights theta_hat = sign 1e3 on a one-node network with phi = 1
    (psi_hat = theta_hat)."""
    ref = paper_reference()
    net = RBFNetwork.constant(3, np.ones(3), 0.0, 12)
    obs = HighGainObserver(1.0, 0.0007)
    return [
        ModelBasedController(PAPER_GAINS, ref, model=GravityModel(sign * 1e4)),
        StateFeedbackNN(PAPER_GAINS, ref, network=net, theta0=sign * 1e3),
        OutputFeedbackNN(PAPER_GAINS, ref, network=net, observer=obs, theta0=sign * 1e3),
    ]


@pytest.mark.parametrize(
    "sign,bound", [(1.0, [12.0, 13.0, 13.0]), (-1.0, [-13.0, -12.0, -13.0])], ids=["upper", "lower"]
)
def test_both_bounds_are_reached_at_the_corners(sign, bound):
    """Both asymmetric bounds are tight. mu = -tanh z1 - K1 tanh z2 + B tanh(psi / B): with the
    tracking error z1 = q - q_d and the velocity error z2 growing towards -inf and a compensation
    beyond mu^+, the torque rises to mu_c^+ = 1 + K1 + mu^+ = (12, 13, 13); with the errors towards
    +inf and a compensation below mu^-, it falls to mu_c^- = -1 - K1 + mu^- = (-13, -12, -13).
    With |z1| = e and |z2| > 500 (K1 tanh z2 saturated) and the budget term at mu^+-, the distance
    to the bound is 1 - tanh e: 0.54 at e = 0.5, 0 (to 1e-12) at e = 20 and 50, for every
    controller; the torque never passes the bound."""
    t = 0.0
    qd, dqd = paper_reference()(t).q, paper_reference()(t).dq
    for c in corner_controllers(sign):
        for e in (0.5, 1.0, 2.0, 5.0, 20.0, 50.0):
            q, dq = qd - sign * e, dqd - sign * 1e3 * e  # z1 = -sign e, z2 < -sign 500
            xc = c.initial_state()
            if not c.uses_velocity:  # the observer's estimate pi2 / rho is the velocity
                xc[-3:] = dq * 0.0007
            out = c.evaluate(t, q, dq if c.uses_velocity else None, xc)
            assert np.all(-sign * out.z2 > 500), (c.kind, out.z2)
            assert np.all(sign * out.tau <= sign * np.array(bound)), (c.kind, e, out.tau)
            gap = sign * (np.array(bound) - out.tau)
            np.testing.assert_allclose(gap, 1.0 - np.tanh(e), rtol=0, atol=1e-12, err_msg=f"{c.kind}, e = {e}")


def test_model_based_term_is_f_inside_the_budget():
    """Where mu^- < f < mu^+ the model-based torque is -tanh z1 - K1 tanh z2 + f exactly."""

    class Small(CubicModel):
        def gravity(self, q):
            return 0.1 * np.ones(3)

        def coriolis_matrix(self, q, dq):
            return np.zeros((3, 3))

        def mass_matrix(self, q):
            return 1e-3 * np.eye(3)

    c = ModelBasedController(PAPER_GAINS, paper_reference(), model=Small())
    q, dq = np.array([0.01, 0.6, 0.02]), np.array([0.4, 0.0, 0.6])
    z1, z2, f = compensation(c, 0.0, q, dq)
    assert np.all(f > PAPER_GAINS.mu_minus) and np.all(f < PAPER_GAINS.mu_plus)
    tau = c.evaluate(0.0, q, dq, np.zeros(0)).tau
    np.testing.assert_allclose(tau, -np.tanh(z1) - 10.0 * np.tanh(z2) + f, rtol=1e-15)


def test_output_feedback_ignores_measured_velocity():
    """The output-feedback controller reads x2 from its observer only: q'_hat = pi2 / rho. Given
    any measured velocity (none, zero, small, large, of either sign, up to 1e300), its torque and
    internal-state derivative are identical (bit for bit) to those without one, and the torque is
    the state-feedback law's at the velocity q'_hat (to 1e-14)."""
    c = controllers()[2]
    sf = controllers()[1]
    assert not c.uses_velocity
    xc = np.random.default_rng(3).normal(size=c.n_states)
    v_hat = xc[-3:] / 0.0007
    np.testing.assert_allclose(c.velocity_estimate(xc), v_hat, rtol=1e-15)
    q = np.array([0.3, 0.5, -0.2])
    ref = c.evaluate(0.5, q, None, xc)
    assert ref.xc_dot.shape == (c.n_states,)
    k = sf.n_states
    want = sf.evaluate(0.5, q, v_hat, xc[:k])
    np.testing.assert_allclose(ref.tau, want.tau, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(ref.xc_dot[:k], want.xc_dot, rtol=1e-14, atol=1e-300)
    # the velocities below change the torque of a law that reads them, by more than 1 N m:
    for dq in ([0.0, 0.0, 0.0], [1e-3, -2.0, 0.5], [1e3, -1e3, 1e3]):
        assert np.max(np.abs(sf.evaluate(0.5, q, np.array(dq), xc[:k]).tau - ref.tau)) > 1.0, dq
    for dq in (
        [0.0, 0.0, 0.0],
        [1e-3, -2.0, 0.5],
        list(v_hat),
        [1e3, -1e3, 1e3],
        [-1e6, 1e6, 3e6],
        [1e12, -1e12, 0.0],
        [1e300, -1e300, 1e300],
    ):
        out = c.evaluate(0.5, q, np.array(dq), xc)
        np.testing.assert_array_equal(out.tau, ref.tau, err_msg=str(dq))
        np.testing.assert_array_equal(out.xc_dot, ref.xc_dot, err_msg=str(dq))
        np.testing.assert_array_equal(out.z2, ref.z2, err_msg=str(dq))


@pytest.mark.parametrize("field,value", [("K", 0.0), ("K1", -1.0), ("mu_plus", 0.0), ("mu_minus", 0.0)])
def test_invalid_gains_rejected(field, value):
    args = dict(K=[1.0], K1=[1.0], mu_plus=[1.0], mu_minus=[-1.0])
    args[field] = [value]
    with pytest.raises(ValueError, match=field):
        BoundedGains.make(**args)


def test_capabilities_say_what_a_controller_has():
    """has_network / has_observer answer from what a controller holds, not its class: the three
    controllers of the method, and a controller of the user's own (not a subclass) that carries a
    network and weights, which the engines then treat as a learning controller."""
    from armbound.control import has_network, has_observer

    found = {c.kind: (has_network(c), has_observer(c)) for c in controllers()}
    assert found == {"model_based": (False, False), "state_feedback": (True, False), "output_feedback": (True, True)}
    sf = next(c for c in controllers() if c.kind == "state_feedback")

    class Own:  # duck-typed: a network and its weights
        network = sf.network

        def theta(self, xc):
            return xc

    assert has_network(Own()) and not has_observer(Own())
    Own.network = None  # a network slot left empty learns nothing
    assert not has_network(Own())
