"""The scalar equations of :mod:`.equations` as NumPy ufuncs (numba ``vectorize``): what the
NumPy-facing objects of :mod:`armbound.control` call, so that each equation has one source for
arrays and for the compiled loops.

Each ufunc is made (loaded from numba's cache, or compiled) on its first call, not on import: a
run that never calls one does not pay for it."""

from __future__ import annotations

import functools
from collections.abc import Callable

from . import equations as eq


def vectorize(signatures: list[str], cache: bool = True) -> Callable:
    """numba's ``vectorize(signatures, cache=cache)``, applied on the function's first call."""

    def wrap(fn: Callable) -> Callable:
        made: list = []

        @functools.wraps(fn)
        def call(*args, **kwargs):
            if not made:
                from numba import vectorize as numba_vectorize

                made.append(numba_vectorize(signatures, cache=cache)(fn))
            return made[0](*args, **kwargs)

        return call

    return wrap


@vectorize(["float64(float64)"], cache=True)
def logcosh(z):
    """``ln cosh z`` elementwise (:func:`armbound.kernels.equations.logcosh`)."""
    return eq.logcosh(z)


@vectorize(["float64(float64)"], cache=True)
def sech2(z):
    """``1 - tanh^2 z`` elementwise (:func:`armbound.kernels.equations.sech2`)."""
    return eq.sech2(z)


@vectorize(["float64(float64)"], cache=True)
def a_over_k(z):
    """``ln(cosh z) / tanh z`` elementwise (:func:`armbound.kernels.equations.a_over_k`)."""
    return eq.a_over_k(z)


@vectorize(["float64(float64)"], cache=True)
def da_over_k(z):
    """Its derivative elementwise (:func:`armbound.kernels.equations.da_over_k`)."""
    return eq.da_over_k(z)


@vectorize(["float64(float64, float64, float64)"], cache=True)
def budget_term(psi, mu_plus, mu_minus):
    """``B tanh(psi / B)`` elementwise (:func:`armbound.kernels.equations.budget_term`)."""
    return eq.budget_term(psi, mu_plus, mu_minus)


@vectorize(["float64(float64, float64, float64, float64, float64, float64)"], cache=True)
def bounded_torque(z1, z2, k0, s0, k1, term):
    """``-tanh z1 - k1 tanh z2 + term`` elementwise
    (:func:`armbound.kernels.equations.bounded_torque`)."""
    return eq.bounded_torque(z1, z2, k0, s0, k1, term)


@vectorize(["float64(float64, boolean)"], cache=True)
def law_signal(z2, tanh_law):
    """The adaptation law's signal elementwise (:func:`armbound.kernels.equations.law_signal`)."""
    return eq.law_signal(z2, tanh_law)


@vectorize(["float64(float64, float64, float64, float64, float64)"], cache=True)
def law_rate(theta, phi, signal, gamma, varsigma):
    """Eq. (32) elementwise (:func:`armbound.kernels.equations.law_rate`)."""
    return eq.law_rate(theta, phi, signal, gamma, varsigma)


@vectorize(["float64(float64, float64)"], cache=True)
def observer_estimate(pi2, rho):
    """Eq. (42) elementwise (:func:`armbound.kernels.equations.observer_estimate`)."""
    return eq.observer_estimate(pi2, rho)


@vectorize(["float64(float64, float64, float64)"], cache=True)
def virtual_control(z1, dqd, k):
    """``alpha = x_d' - A(z1)`` elementwise (:func:`armbound.kernels.equations.virtual_control`)."""
    return eq.virtual_control(z1, dqd, k)
