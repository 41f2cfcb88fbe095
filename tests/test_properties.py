"""Property-based tests (Hypothesis): the torque of every controller is finite and inside
[mu_c^-, mu_c^+] for any finite state, reference, weights and gains in their valid ranges,
including extreme magnitudes; non-finite inputs raise instead of giving a torque.

The Hypothesis profile (conftest.py) is derandomized, so the examples are the same on every run,
and sets the number of examples per test: 1000 under HYPOTHESIS_PROFILE=ci, 25 under "dev" (the
default).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from armbound.control import BoundedGains, ModelBasedController, OutputFeedbackNN, StateFeedbackNN
from armbound.control.base import NonFiniteInput
from armbound.control.observer import HighGainObserver
from armbound.control.rbf import RBFNetwork
from armbound.control.reference import Sinusoid
from armbound.control.sampled import SampledController


def magnitudes(lo: float, hi: float):
    """Positive floats spread over the decades from ``lo`` to ``hi``."""
    return st.floats(np.log10(lo), np.log10(hi)).map(lambda e: float(10.0**e))


def signed(bound: float):
    """Finite floats of either sign up to ``bound`` in magnitude, over all decades."""
    return st.one_of(
        st.floats(-bound, bound, allow_nan=False, allow_infinity=False),
        st.tuples(st.sampled_from([-1.0, 1.0]), magnitudes(1e-300, bound)).map(lambda p: p[0] * p[1]),
    )


@st.composite
def problems(draw, n_max: int = 3):
    """A controller's gains, reference, state and time, with n in 1..n_max joints."""
    n = draw(st.integers(1, n_max))
    vec = lambda s: np.array(draw(st.lists(s, min_size=n, max_size=n)))  # noqa: E731
    gains = BoundedGains.make(
        K=vec(magnitudes(1e-3, 1e4)),
        K1=vec(magnitudes(1e-3, 1e4)),
        mu_plus=vec(magnitudes(1e-6, 1e4)),
        mu_minus=-vec(magnitudes(1e-6, 1e4)),
    )
    ref = Sinusoid(
        amplitude=vec(signed(1e3)), omega=vec(magnitudes(1e-3, 1e3)), phase=vec(signed(10.0)), offset=vec(signed(1e3))
    )
    q, dq = vec(signed(1e8)), vec(signed(1e8))
    t = draw(st.floats(0.0, 1e5))
    return n, gains, ref, q, dq, t


def _network(n: int, scale: float, seed: int) -> RBFNetwork:
    rng = np.random.default_rng(seed)
    return RBFNetwork(rng.uniform(-2, 2, size=(8, 4 * n)), np.full(8, 0.5), np.full(n, 1e3), 1e-3)


def _check(tau, gains):
    assert np.all(np.isfinite(tau)), tau
    assert np.all(tau <= gains.torque_upper) and np.all(tau >= gains.torque_lower), (tau, gains)


class _RandomModel:
    """Any dynamics: M symmetric positive definite, C and G arbitrary, of extreme size."""

    def __init__(self, n: int, scale: float, seed: int):
        rng = np.random.default_rng(seed)
        a = rng.normal(size=(n, n))
        self.m = scale * (a @ a.T + n * np.eye(n))
        self.c = scale * rng.normal(size=(n, n))
        self.g = scale * rng.normal(size=n)

    def mass_matrix(self, q):
        return self.m

    def coriolis_matrix(self, q, dq):
        return self.c

    def gravity(self, q):
        return self.g


@given(problems(), magnitudes(1e-6, 1e12), st.integers(0, 2**32 - 1))
def test_model_based_torque_is_bounded(problem, scale, seed):
    n, gains, ref, q, dq, t = problem
    c = ModelBasedController(gains, ref, model=_RandomModel(n, scale, seed))
    _check(c.evaluate(t, q, dq, c.initial_state()).tau, gains)


@given(problems(), magnitudes(1e-6, 1e12), st.integers(0, 2**32 - 1))
def test_state_feedback_torque_is_bounded(problem, weight_scale, seed):
    """The NumPy controller and the compiled sampled-data step, for weights of any size."""
    n, gains, ref, q, dq, t = problem
    c = StateFeedbackNN(gains, ref, network=_network(n, 1.0, seed))
    xc = np.random.default_rng(seed).normal(scale=weight_scale, size=c.n_states)
    _check(c.evaluate(t, q, dq, xc).tau, gains)
    rt = SampledController(c, dt=1e-3)
    rt.xc[:] = xc
    _check(rt.step(t, q, dq), gains)


@given(problems(), magnitudes(1e-6, 1e6), magnitudes(1e-6, 1e12), magnitudes(1e-6, 1e-1), st.integers(0, 2**32 - 1))
def test_output_feedback_torque_is_bounded_during_peaking(problem, weight_scale, pi_scale, rho, seed):
    """The observer state pi of any size (q'_hat = pi2 / rho peaks to 1e13 and beyond)."""
    n, gains, ref, q, _, t = problem
    obs = HighGainObserver(1.0, rho)
    c = OutputFeedbackNN(gains, ref, network=_network(n, 1.0, seed), observer=obs)
    rng = np.random.default_rng(seed)
    xc = np.concatenate((rng.normal(scale=weight_scale, size=n * 8), rng.normal(scale=pi_scale, size=2 * n)))
    _check(c.evaluate(t, q, None, xc).tau, gains)
    rt = SampledController(c, dt=1e-4)
    rt.xc[:] = xc
    _check(rt.step(t, q), gains)


@given(
    problems(),
    st.sampled_from([np.nan, np.inf, -np.inf]),
    st.sampled_from(["t", "q", "dq"]),
    st.integers(0, 2),
    st.sampled_from(["model_based", "state_feedback", "output_feedback"]),
)
def test_non_finite_input_raises(problem, bad, where, index, kind):
    """A real-time loop must never send NaN: a step given a NaN or infinite t, q or q' raises."""
    n, gains, ref, q, dq, t = problem
    if kind == "model_based":
        c = ModelBasedController(gains, ref, model=_RandomModel(n, 1.0, 0))
    elif kind == "state_feedback":
        c = StateFeedbackNN(gains, ref, network=_network(n, 1.0, 0))
    else:
        c = OutputFeedbackNN(gains, ref, network=_network(n, 1.0, 0), observer=HighGainObserver(1.0, 1e-3))
        if where == "dq":
            where = "q"  # output feedback reads no velocity
    q, dq = q.copy(), dq.copy()
    if where == "t":
        t = bad
    else:
        (q if where == "q" else dq)[index % n] = bad
    rt = SampledController(c, dt=1e-3)
    before = rt.xc.copy()
    with pytest.raises(NonFiniteInput, match="non-finite"):
        rt.step(t, q, dq if c.uses_velocity else None)
    np.testing.assert_array_equal(rt.xc, before)  # nothing advanced
    with pytest.raises(NonFiniteInput):
        c.evaluate(t, q, dq if c.uses_velocity else None, c.initial_state())
