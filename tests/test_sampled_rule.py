"""The rate rule for a sampled loop: its linearised loop against state space written out by hand,
its noise prediction against a simulation of that loop, the gains init writes for a rate, the
per-joint K0, and the high-frequency torque metric against a closed form."""

from __future__ import annotations

import numpy as np
import pytest

from armbound.io.results import high_frequency_fraction
from armbound.sim.discrete_loop import analyse


def _state_space(m, dt, k0, k1, k, delay, a):
    """The sampled loop of one joint written out as x[k+1] = F x[k] + E n[k], with the plant (e,
    e'), the filtered difference v and its last measurement, and a delay line of the torque's
    inputs; returns (F, E, c) with mu = c x. Independent of discrete_loop's polynomials."""
    kp = k0 + 0.5 * k1 * k
    # state: e, ed, y_prev, v, then delay line of (y, v) pairs delivered late: d pairs
    size = 4 + 2 * delay
    F = np.zeros((size, size))
    E = np.zeros(size)

    # the measurement y_k = e_k + n_k; v_k = (1 - a) v_{k-1} + a (y_k - y_{k-1}) / dt
    # the controller uses (y, v) from `delay` samples ago: mu_k = -(kp y_{k-d} + k1 v_{k-d})
    # rows are built as linear maps of the current state and n_k
    def y_row():
        r = np.zeros(size)
        r[0] = 1.0
        return r, 1.0  # e_k + n_k

    yr, yn = y_row()
    vr = (1.0 - a) * np.eye(size)[3] + a / dt * (yr - np.eye(size)[2])
    vn = a / dt * yn
    if delay == 0:
        mu_r, mu_n = -(kp * yr + k1 * vr), -(kp * yn + k1 * vn)
    else:
        base = 4 + 2 * (delay - 1)  # the oldest pair
        mu_r, mu_n = -(kp * np.eye(size)[base] + k1 * np.eye(size)[base + 1]), 0.0
    # plant, exact ZOH
    F[0] = np.eye(size)[0] + dt * np.eye(size)[1] + dt * dt / (2 * m) * mu_r
    E[0] = dt * dt / (2 * m) * mu_n
    F[1] = np.eye(size)[1] + dt / m * mu_r
    E[1] = dt / m * mu_n
    F[2], E[2] = yr, yn  # y_prev <- y_k
    F[3], E[3] = vr, vn  # v <- v_k
    if delay:
        # shift the line: newest pair at 4, 5
        for j in range(delay - 1, 0, -1):
            F[4 + 2 * j] = np.eye(size)[4 + 2 * (j - 1)]
            F[5 + 2 * j] = np.eye(size)[5 + 2 * (j - 1)]
        F[4], E[4] = yr, yn
        F[5], E[5] = vr, vn
    return F, E, mu_r, mu_n


@pytest.mark.parametrize("m", [4e-5, 1e-3, 0.3])
@pytest.mark.parametrize("delay", [0, 1, 2])
def test_poles_match_the_state_space(m, delay):
    """The spectral radius of the loop's characteristic polynomial equals that of the state-space
    matrix written out by hand (filtered differences, tau = 2 dt), to 1e-9."""
    dt, k0, k1, k = 1e-3, 1.0, 0.02, 50.0
    a = dt / (2 * dt + dt)
    F, *_ = _state_space(m, dt, k0, k1, k, delay, a)
    expected = float(np.max(np.abs(np.linalg.eigvals(F))))
    got = analyse(m, dt, k0, k1, k, delay, "difference", 2 * dt).radius
    assert got == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_noise_prediction_matches_a_simulation_of_the_loop():
    """The predicted RMS of the high-frequency torque (noise 1e-4 rad, 1 sample of delay) against
    the same linear loop driven by white noise for 2e5 samples: within 3 %."""
    m, dt, k0, k1, k, delay, noise = 2e-3, 1e-3, 1.0, 0.5, 50.0, 1, 1e-4
    a = 1.0 / 3.0
    F, E, mu_r, mu_n = _state_space(m, dt, k0, k1, k, delay, a)
    rng = np.random.default_rng(1)
    x = np.zeros(F.shape[0])
    n_steps = 200_000
    mu = np.empty(n_steps)
    for i, nk in enumerate(noise * rng.standard_normal(n_steps)):
        mu[i] = mu_r @ x + mu_n * nk
        x = F @ x + E * nk
    w = 21
    avg = np.convolve(mu, np.full(w, 1.0 / w), mode="same")
    measured = float(np.sqrt(np.mean((mu - avg)[1000:-1000] ** 2)))
    predicted = analyse(m, dt, k0, k1, k, delay, "difference", 2 * dt, noise=noise).hf_torque
    assert predicted == pytest.approx(measured, rel=0.03)


def test_an_unstable_loop_is_reported_unstable():
    """A wrist of 1e-5 kg m^2 with the paper's unit tanh(z1) coefficient and one sample of delay is
    unstable at 1 kHz whatever the velocity source; K0 = 0.05 with K1 = 1e-3 holds it."""
    for velocity in ("measured", "difference", "observer"):
        a = analyse(1e-5, 1e-3, 1.0, 0.01, 50.0, 1, velocity, rho=2e-3)
        assert a.radius > 1.0 and a.hf_torque == np.inf
    b = analyse(1e-5, 1e-3, 0.05, 1e-3, 50.0, 1, "difference")
    assert b.radius < 1.0


def test_high_frequency_fraction_closed_form():
    """A 100 Hz sine of amplitude A on a slow 0.2 Hz swing, sampled at 1 kHz: the 21-sample centred
    moving average passes sin(pi f N dt) / (N sin(pi f dt)) of the sine (and all of the swing),
    so the high-frequency RMS is A (1 - that) / sqrt(2); as a fraction of the half-range 10."""
    dt, f, amp = 1e-3, 100.0, 0.3
    t = np.arange(0.0, 10.0, dt)
    mu = amp * np.sin(2 * np.pi * f * t) + 5.0 * np.sin(2 * np.pi * 0.2 * t)
    mu = np.column_stack([mu, np.zeros_like(t)])
    got = high_frequency_fraction(t, mu, np.array([-10.0, -1.0]), np.array([10.0, 1.0]))
    n = 21
    h = np.sin(np.pi * f * n * dt) / (n * np.sin(np.pi * f * dt))
    assert got[0] == pytest.approx(amp * (1 - h) / np.sqrt(2) / 10.0, rel=2e-3)
    assert got[1] == 0.0


def test_k0_bounds_and_torque():
    """With K0 and z1_scale s0 the bounds are +-(K0 + K1 + |mu|) and the torque is
    -K0 tanh(z1 / s0) - K1 tanh z2 + term written out (Remark 1 with the paper's 1 replaced by
    K0)."""
    from armbound.control.base import BoundedGains, bounded_torque, budgets_for

    g = BoundedGains.make([10.0, 10.0], [2.0, 3.0], [4.0, 5.0], [-6.0, -7.0], [0.25, 1.0], [0.05, 1.0])
    np.testing.assert_allclose(g.torque_upper, [0.25 + 2 + 4, 1 + 3 + 5], rtol=1e-15)
    np.testing.assert_allclose(g.torque_lower, [-(0.25 + 2 + 6), -(1 + 3 + 7)], rtol=1e-15)
    z1, z2, term = np.array([0.3, -2.0]), np.array([-0.1, 5.0]), np.array([1.5, -0.5])
    expected = -np.array([0.25, 1.0]) * np.tanh(z1 / np.array([0.05, 1.0])) - np.array([2.0, 3.0]) * np.tanh(z2) + term
    np.testing.assert_allclose(bounded_torque(z1, z2, g.K1, term, g.K0, g.z1_scale), expected, rtol=1e-14)
    up, lo = budgets_for(g.K1, g.torque_lower, g.torque_upper, g.K0)
    np.testing.assert_allclose(up, g.mu_plus, rtol=1e-12)
    np.testing.assert_allclose(lo, g.mu_minus, rtol=1e-12)
    with pytest.raises(ValueError, match="K0 must be > 0"):
        BoundedGains.make([1.0], [1.0], [1.0], [-1.0], [0.0])
    with pytest.raises(ValueError, match="z1_scale must be > 0"):
        BoundedGains.make([1.0], [1.0], [1.0], [-1.0], [1.0], [0.0])


@pytest.mark.parametrize(
    "velocity, delay, limit",
    [("measured", 0, 2.0), ("measured", 1, 1.0), ("difference", 0, 2.0), ("difference", 1, 0.718)],
)
def test_the_z2_loop_limit_on_dt_k1_over_m(velocity, delay, limit):
    """The z2 loop alone (K0, K -> 0) is stable up to dt K1 / m = 2 without delay (z = 1 - dt K1 /
    m), 1 with one sample of delay (z^2 - z + dt K1 / m: |z| = 1 at 1), and 0.718 behind the
    default difference filter (tau = 2 dt) with that delay; the bisection finds each to 1e-3."""
    lo, hi = 0.01, 5.0
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        stable = analyse(1.0, 1e-3, 1e-9, mid * 1e3, 1e-9, delay, velocity).radius < 1.0
        lo, hi = (mid, hi) if stable else (lo, mid)
    assert lo == pytest.approx(limit, abs=1e-3)


def _simulate(text: str, tmp_path, name: str, duration: float):
    from armbound import load
    from armbound.sim.simulation import simulate

    f = tmp_path / f"{name}.toml"
    f.write_text(text)
    s = load(f)
    return s, simulate(s, duration)


def test_a_light_arm_at_1khz_with_delay(tmp_path):
    """The SO-101 (a 0.5 kg arm: shoulder_lift meets 1.2e-3 kg m^2) at 1 kHz with filtered encoder
    differences, noise, quantisation and one sample of delay. init's continuous file made sampled
    by hand leaves its envelope within 1 s, and the rule warns first; init --mode sampled refuses
    1 kHz, naming the joint and a faster rate; at that rate its file holds for 1 s inside the
    bounds, with high-frequency torque under 5 % of each half-range and no warning."""
    import re

    from armbound.errors import StarterError
    from armbound.io.starter import gains_file
    from armbound.sim.rates import check_rates

    sim = (
        'output_dt = 0.001\nmode = "sampled"\ncontrol_rate = 1000\nvelocity = "difference"\n'
        "noise_q = 1e-4\nquantization_q = 4.79e-5\ndelay_samples = 1\n"
    )
    before = gains_file("so101", out=tmp_path / "a.toml").replace("output_dt = 0.01   # [s]", sim)
    s, r = _simulate(before, tmp_path, "a", 1.0)
    assert check_rates(s), "the rule stayed silent"
    assert not r.complete, "the continuous gains held at 1 kHz with delay"
    with pytest.raises(StarterError, match=r"too light for that rate; give --control-rate (\d+)") as err:
        gains_file("so101", mode="sampled", control_rate=1000, velocity="difference", delay=1)
    rate = float(re.search(r"--control-rate ([\d.e+]+)", str(err.value)).group(1))
    assert 1000 < rate <= 2500  # 2441 Hz (1.25^4 kHz): the sag within SAG_WARN at that rate
    after = gains_file("so101", out=tmp_path / "b.toml", mode="sampled", control_rate=rate, delay=1, duration=1.0)
    s, r = _simulate(after, tmp_path, "b", 1.0)
    assert check_rates(s) == []
    assert r.complete, r.message
    tr = r.trajectory
    assert np.all(tr.mu >= r.torque_lower) and np.all(tr.mu <= r.torque_upper)
    hf = high_frequency_fraction(tr.t, tr.mu, r.torque_lower, r.torque_upper, settle=0.3)
    assert np.all(hf < 0.05), hf


@pytest.mark.parametrize("velocity", ["measured", "difference", "observer"])
@pytest.mark.parametrize("delay", [0, 1])
def test_the_coupled_loop_on_a_diagonal_inertia_is_the_joints_alone(velocity, delay):
    """With a diagonal M the coupled loop falls apart into its joints: its radius, its smallest
    damping and each joint's noise-driven torque (integrated over frequency) equal the per-joint
    analysis (roots of the polynomial, impulse response) to 1e-3."""
    from armbound.sim.discrete_loop import analyse_coupled

    m = np.array([2e-3, 0.3, 1e-4])
    k0, k1, k = [1.0, 1.0, 0.2], [0.5, 20.0, 0.01], [50.0, 50.0, 50.0]
    c = analyse_coupled(np.diag(1 / m), 1e-3, k0, k1, k, delay, velocity, 2e-3, 2.0, 2e-3, noise=1e-4, fast=60.0)
    alone = [
        analyse(m[i], 1e-3, k0[i], k1[i], k[i], delay, velocity, 2e-3, 2.0, 2e-3, noise=1e-4, fast=60.0)
        for i in range(3)
    ]
    assert c.radius == pytest.approx(max(a.radius for a in alone), rel=1e-9)
    assert c.zeta == pytest.approx(min(a.zeta for a in alone), rel=1e-6)
    np.testing.assert_allclose(c.hf_torque, [a.hf_torque for a in alone], rtol=1e-3)


@pytest.mark.parametrize("velocity", ["measured", "difference", "observer"])
@pytest.mark.parametrize("delay", [0, 1, 2])
def test_the_modal_frequency_response_equals_the_dense_solve(velocity, delay, monkeypatch):
    """The coupled loop's noise-driven torque through F's eigenvectors equals the one from a
    dense solve at every frequency, to 1e-8, on a full (coupled) inertia."""
    from armbound.sim import discrete_loop

    rng = np.random.default_rng(3)
    a = rng.standard_normal((3, 3))
    m = a @ a.T + np.diag([2e-3, 0.3, 1e-4])
    args = (np.linalg.inv(m), 1e-3, [1.0, 1.0, 0.2], [0.5, 20.0, 0.01], [50.0, 50.0, 50.0], delay, velocity)
    kw = dict(tau=2e-3, lambda1=2.0, rho=2e-3, noise=1e-4, fast=60.0)
    monkeypatch.setattr(discrete_loop, "MODAL_CONDITION", np.inf)  # every matrix takes the modal form
    modal = discrete_loop.analyse_coupled(*args, **kw)
    monkeypatch.setattr(discrete_loop, "MODAL_CONDITION", 0.0)  # every matrix takes the solve
    dense = discrete_loop.analyse_coupled(*args, **kw)
    assert modal.radius < 1.0
    np.testing.assert_allclose(modal.hf_torque, dense.hf_torque, rtol=1e-8)
