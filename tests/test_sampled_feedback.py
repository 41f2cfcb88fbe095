"""The sampled loop's share for the tracking design's feedback k_f, the sag the rule warns about,
and init's search for the lowest rate at which the coupled loop holds an arm."""

from __future__ import annotations

import numpy as np
import pytest

from armbound.sim import rates
from armbound.sim.rates import AlongReference, SampledLoop, joint_loop, sag, sampled_feedback

#: 1 kHz, one sample of delay, filtered differences, init's encoder (noise 1e-4 rad RMS and a
#: 2^17-count quantisation).
LOOP = SampledLoop(1e-3, 1, "difference", 2e-3, float(np.hypot(1e-4, 4.79e-5 / np.sqrt(12.0))))


def _along(m: np.ndarray, g: np.ndarray) -> AlongReference:
    """A reference along which M is constant and diagonal (joints that do not couple)."""
    minv = np.repeat(np.diag(1.0 / m)[None], 3, axis=0)
    return AlongReference(m.copy(), m.copy(), m.copy(), g, minv)


def test_feedback_takes_what_the_rate_leaves():
    """A heavy joint whose K1 its effort keeps small gets k_f > 0, and its loop with K1 + k_f
    passes the rule with the design's margins while 1 / SCALE_STEP more would not (the search
    stops at the first passing step); a light joint whose K1 is already at the rate's limit gets 0."""
    m = np.array([2.0, 2e-4])  # [kg m^2]: a shoulder, a light wrist
    along = _along(m, np.array([10.0, 0.01]))
    k1 = np.array([5.0, 0.05])
    k0, s0, k = np.ones(2), np.ones(2), np.array([5.0, 50.0])
    half = np.array([50.0, 2.0])
    kf = sampled_feedback(along, LOOP, k0, s0, k1, k, half, 4000.0, None)
    assert kf[0] > 0.0 and kf[1] == 0.0
    total = k1[0] + kf[0]
    a = joint_loop(LOOP, m[0], 1.0, total, k[0], 2.0, None)
    assert a.radius < 1.0 and a.zeta >= rates.DESIGN_ZETA and a.hf_torque <= rates.DESIGN_HF * half[0]
    b = joint_loop(LOOP, m[0], 1.0, total / rates.SCALE_STEP, k[0], 2.0, None)
    assert not (b.radius < 1.0 and b.zeta >= rates.DESIGN_ZETA and b.hf_torque <= rates.DESIGN_HF * half[0])
    # the light joint's K1 alone already breaks the design margins: nothing is left for k_f
    c = joint_loop(LOOP, m[1], 1.0, k1[1] * (1 + rates.KF_FLOOR), k[1], 2.0, None)
    assert not (c.radius < 1.0 and c.zeta >= rates.DESIGN_ZETA and c.hf_torque <= rates.DESIGN_HF * half[1])


def test_feedback_is_bounded_by_the_continuous_rule():
    """Where the loop would allow more, k_f stops at the continuous rule's 4000 /s x M_ii - K1
    (a quiet encoder at 10 kHz on a heavy joint)."""
    m = np.array([5.0])
    along = _along(m, np.array([1.0]))
    quiet = SampledLoop(1e-4, 0, "difference", 2e-4, 1e-9)
    kf = sampled_feedback(along, quiet, np.ones(1), np.ones(1), np.array([1.0]), np.array([1.0]), [1e4], 4000.0, None)
    assert kf[0] == pytest.approx(4000.0 * 5.0 - 1.0, rel=1e-12)


@pytest.mark.parametrize("k1", [0.5, 2.0, 10.0])
def test_sag_solves_its_equation(k1):
    """The sag is the root of K0 tanh(e / s0) + K1 tanh(K ln cosh e / tanh e) = g, to 1e-10 N m."""
    k0, k, g, s0 = 0.7, 20.0, 1.1, 0.2
    e = sag(k0, k1, k, g, s0)
    a = np.log(np.cosh(e)) / np.tanh(e)
    assert k0 * np.tanh(e / s0) + k1 * np.tanh(k * a) == pytest.approx(g, abs=1e-10)
    assert sag(k0, 0.1, k, 1.0, s0) == float("inf")  # K0 + K1 below the load: it cannot hold


@pytest.mark.parametrize("lowest", [1, 2, 5, 10])
def test_coupled_rate_is_the_lowest_that_holds(monkeypatch, lowest):
    """init's bisection over the rate x 1.25^j names the lowest j at which the design holds
    (here a rule that holds from the j-th step on), and inf where none up to the last does."""
    from armbound.io import starter

    class _Rule:
        def __init__(self, too_light):
            self.too_light = too_light

    tried = []

    def fake_rule_gains(plant, reference, duration, rate, lam, rho, loop):
        j = round(np.log(rate / 1000.0) / np.log(starter.COUPLED_RATE_STEP))
        tried.append(j)
        assert loop.rate == pytest.approx(rate)
        return _Rule({} if j >= lowest else {"joint": float("nan")})

    monkeypatch.setattr(rates, "rule_gains", fake_rule_gains)

    class _Setup:
        plant = None

        class controller:
            reference = None

    got = starter._coupled_rate(_Setup, 20.0, 1000.0, None, LOOP)
    assert got == pytest.approx(1000.0 * starter.COUPLED_RATE_STEP**lowest)
    assert len(tried) <= 1 + int(np.ceil(np.log2(starter.COUPLED_RATE_STEPS)))
    tried.clear()
    monkeypatch.setattr(rates, "rule_gains", lambda *a: _Rule({"joint": float("nan")}))
    assert starter._coupled_rate(_Setup, 20.0, 1000.0, None, LOOP) == float("inf")
