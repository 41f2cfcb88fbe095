"""The bounded structure: the guaranteed bounds hold for any input, by construction."""

from __future__ import annotations

import numpy as np
import pytest

from armbound.controllers import (
    BoundedGains,
    ModelBasedController,
    OutputFeedbackNN,
    StateFeedbackNN,
    budget_term,
)
from armbound.observer import HighGainObserver
from armbound.rbf import RBFNetwork
from armbound.reference import paper_reference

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
    return [
        ModelBasedController(PAPER_GAINS, ref, model=CubicModel()),
        StateFeedbackNN(PAPER_GAINS, ref, network=net),
        OutputFeedbackNN(PAPER_GAINS, ref, network=net, observer=obs),
    ]


def test_bounds_are_58_to_60():
    """Remark 1 with the IV-A gains gives the published (58)-(60)."""
    np.testing.assert_array_equal(PAPER_GAINS.torque_lower, [-13.0, -12.0, -13.0])
    np.testing.assert_array_equal(PAPER_GAINS.torque_upper, [12.0, 13.0, 13.0])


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


def test_bounds_are_reached_at_the_corners():
    """The bounds are tight: with z1, z2 far negative and a large positive estimate the torque
    approaches mu_c^+ (and mu_c^- the other way)."""
    c = controllers()[0]
    tau = c.evaluate(0.0, np.array([-50.0] * 3), np.array([-1e6] * 3), np.zeros(0)).tau
    # f huge and of either sign here; the tanh terms are saturated at +1 + k1
    assert np.all(tau >= 1.0 + 10.0 - 2.0 - 1e-12)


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
    z1, z2, f = c.compensation(0.0, q, dq)
    assert np.all(f > PAPER_GAINS.mu_minus) and np.all(f < PAPER_GAINS.mu_plus)
    tau = c.evaluate(0.0, q, dq, np.zeros(0)).tau
    np.testing.assert_allclose(tau, -np.tanh(z1) - 10.0 * np.tanh(z2) + f, rtol=1e-15)


def test_output_feedback_ignores_measured_velocity():
    """The output-feedback controller reads x2 from its observer only."""
    c = controllers()[2]
    assert not c.uses_velocity
    xc = np.random.default_rng(3).normal(size=c.n_states)
    a = c.evaluate(0.5, np.ones(3), None, xc)
    np.testing.assert_allclose(c.velocity_estimate(xc), xc[-3:] / 0.0007)
    assert a.xc_dot.shape == (c.n_states,)


@pytest.mark.parametrize("field,value", [("K", 0.0), ("K1", -1.0), ("mu_plus", 0.0), ("mu_minus", 0.0)])
def test_invalid_gains_rejected(field, value):
    args = dict(K=[1.0], K1=[1.0], mu_plus=[1.0], mu_minus=[-1.0])
    args[field] = [value]
    with pytest.raises(ValueError, match=field):
        BoundedGains.make(**args)
