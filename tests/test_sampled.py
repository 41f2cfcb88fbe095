"""Sampled-data mode and the real-time controller step."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import PAPER, gains_file, run_cli
from scipy.integrate import solve_ivp

from armbound.control import NonFiniteInput
from armbound.control.sampled import SampledController
from armbound.io.build import load
from armbound.sim.simulation import simulate


def _sampled(key, **update):
    s = load(PAPER[key])
    s.simulation = s.simulation.model_copy(update={"mode": "sampled", **update})
    return s


def test_sampled_10khz_agrees_with_continuous_iv_a():
    """IV-A over 2 s: at 10 kHz the sampled-data loop stays within 1e-4 of continuous time on
    joints 1 and 3 and within 1e-2 on joint 2 (M22 ~ 1e-4 kg m^2 near q3 = 0 makes the discrete
    z2 loop of joint 2 chatter briefly), and 10 kHz is at least 5x closer than 1 kHz."""
    cont = simulate(load(PAPER["A"]), duration=2.0).trajectory.q
    dev = {}
    for rate in (1e3, 1e4):
        res = simulate(_sampled("A", control_rate=rate), duration=2.0)
        assert res.complete
        dev[rate] = np.abs(res.trajectory.q - cont).max(axis=0)
    assert dev[1e4][0] < 1e-4 and dev[1e4][2] < 1e-4 and dev[1e4][1] < 1e-2, dev
    assert np.all(dev[1e4] * 5 < dev[1e3]), dev


def test_noise_is_reproducible_from_its_seed():
    runs = [simulate(_sampled("B", noise_q=1e-4, seed=seed), duration=0.3).trajectory for seed in (7, 7, 8)]
    clean = simulate(_sampled("B"), duration=0.3).trajectory
    np.testing.assert_array_equal(runs[0].q, runs[1].q)
    np.testing.assert_array_equal(runs[0].mu, runs[1].mu)
    assert np.abs(runs[0].mu - runs[2].mu).max() > 1e-6
    assert np.abs(runs[0].mu - clean.mu).max() > 1e-6


def test_sampled_torques_within_bounds():
    res = simulate(_sampled("C", control_rate=1000.0), duration=1.0)
    mu = res.trajectory.mu
    assert np.all(mu >= res.torque_lower) and np.all(mu <= res.torque_upper)


def test_weight_update_is_exact_under_zero_order_hold():
    """With phi and z2 held, theta(t + dt) = e^{-g s dt} theta - (1 - e^{-g s dt}) / s * phi z2."""
    s = load(PAPER["B"])
    c = s.controller
    c.network = type(c.network)(c.network.centres, c.network.eta2, c.network.gamma, 0.3, c.network.grid_levels)
    dt = 0.01
    rt = SampledController(c, dt)
    rng = np.random.default_rng(9)
    rt.xc[:] = rng.normal(size=rt.xc.shape)
    theta0 = c.theta(rt.xc).copy()
    q, dq = s.q0 + 0.1, np.array([0.2, -0.1, 0.3])
    z1, alpha, z2, _ = c.errors(0.4, q, dq)
    phi = c.network.phi(np.concatenate((q, dq, z1, z2)))
    rt.step(0.4, q, dq)
    g = c.network.gamma[:, None]
    decay = np.exp(-g * 0.3 * dt)
    expected = decay * theta0 - (1 - decay) / 0.3 * np.outer(z2, phi)
    np.testing.assert_allclose(c.theta(rt.xc), expected, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("rho", [None, (7e-4, 2e-4, 3e-3)])
def test_observer_discretisation_is_exact(rho):
    """The observer step equals the continuous observer integrated over dt with x1 held (the
    paper's rho, and one rho per joint)."""
    import dataclasses

    from armbound.control.observer import HighGainObserver

    s = load(PAPER["C"])
    c = s.controller
    if rho is not None:
        c = dataclasses.replace(c, observer=HighGainObserver(c.observer.lambda1, np.array(rho)))
    dt = 1e-3  # larger than rho: explicit Euler would diverge
    rt = SampledController(c, dt)
    q = np.array([0.3, -0.2, 0.5])
    pi0 = np.array([0.1, 0.0, -0.1, 1e-4, -2e-4, 0.0])
    rt.xc[-6:] = pi0
    rt.step(0.0, q)
    o = c.observer

    def rhs(t, p):
        d1, d2 = o.derivative(p[:3], p[3:], q)
        return np.concatenate((d1, d2))

    ref = solve_ivp(rhs, (0.0, dt), pi0, method="Radau", rtol=1e-12, atol=1e-15).y[:, -1]
    np.testing.assert_allclose(rt.xc[-6:], ref, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("key", ["A", "B", "C"])
def test_step_rejects_non_finite_input(key):
    s = load(PAPER[key])
    rt = SampledController(s.controller, 1e-3)
    before = rt.xc.copy()
    for bad in (np.array([np.nan, 0.0, 0.0]), np.array([0.0, np.inf, 0.0])):
        with pytest.raises(NonFiniteInput):
            rt.step(0.0, bad, np.zeros(3))
    np.testing.assert_array_equal(rt.xc, before)


@pytest.mark.parametrize("key", ["B", "C"])
def test_step_torque_within_bounds_for_extreme_inputs(key):
    s = load(PAPER[key])
    rt = SampledController(s.controller, 1e-3)
    rng = np.random.default_rng(11)
    for k in range(300):
        scale = 10.0 ** rng.uniform(-3, 6)
        tau = rt.step(k * 1e-3, rng.normal(scale=scale, size=3), rng.normal(scale=scale, size=3))
        assert np.all(tau <= rt.controller.torque_upper) and np.all(tau >= rt.controller.torque_lower)


def test_sampled_mode_keys_rejected_in_continuous_mode(tmp_path, capsys):
    path = gains_file(
        tmp_path,
        PAPER["A"],
        ("output_dt = 0.01                # [s]: 2,001 samples", "output_dt = 0.01\ncontrol_rate = 500.0"),
        name="bad.toml",
    )
    assert run_cli(path, figures=True, motion=True) == 2
    assert "simulation.control_rate = 500.0: applies to simulation.mode = 'sampled' only" in capsys.readouterr().err


def test_several_files_run_in_parallel(tmp_path, capsys):
    """`armbound run A B` runs each in its own process and writes each folder."""
    code = run_cli(PAPER["A"], PAPER["B"], duration=0.2, out=tmp_path, motion=True)
    out = capsys.readouterr().out
    assert code == 0
    assert "processes" in out and "paper_model_based" in out and "paper_state_feedback" in out
    for name, kind in (("paper_model_based", "model_based"), ("paper_state_feedback", "state_feedback")):
        m = json.loads((tmp_path / name / "metrics.json").read_text())
        assert m["complete"] and m["controller"] == kind


@pytest.mark.parametrize("rate, every", [(500.0, 2e-3), (1000.0, 1e-3), (2500.0, 8e-4), (300.0, 1.0 / 300.0)])
def test_default_output_grid_follows_the_control_rate(tmp_path, rate, every):
    """A sampled file without output_dt records whole control periods, the number nearest 1 ms
    (at least one): a 500 Hz file no longer fails on the 1 ms default."""
    f = gains_file(
        tmp_path,
        PAPER["B"],
        ("output_dt = 0.01                # [s]: 2,001 samples\n", ""),
        ("[simulation]\n", f'[simulation]\nmode = "sampled"\ncontrol_rate = {rate}\n'),
        name="sampled.toml",
    )
    assert "output_dt" not in f.read_text()
    setup = load(f)
    assert setup.simulation.output_dt == pytest.approx(every, rel=1e-12)
    res = simulate(setup, duration=0.02)
    assert res.complete
    np.testing.assert_allclose(np.diff(res.trajectory.t), every, rtol=1e-9)


def test_difference_velocity_closed_forms():
    """Backward differences through tau v' + v = q' (backward Euler): exact differences with
    tau = 0; on a ramp q = a t, v_k = a (1 - (1 - alpha)^k), alpha = dt / (tau + dt); on
    q = sin(w t), the steady-state gain of H(z) = alpha (1 - 1/z) / dt / (1 - (1 - alpha) / z)."""
    from armbound.control.sampled import DifferenceVelocity

    dt, tau = 1e-3, 2e-3
    raw = DifferenceVelocity(1, dt, 0.0)
    rng = np.random.default_rng(1)
    qs = np.cumsum(rng.normal(size=50))
    vs = [raw.update(np.array([q]))[0] for q in qs]
    np.testing.assert_allclose(vs[1:], np.diff(qs) / dt, rtol=1e-12)
    ramp = DifferenceVelocity(1, dt, tau)
    alpha = dt / (tau + dt)
    v = [ramp.update(np.array([0.7 * k * dt]))[0] for k in range(40)]
    np.testing.assert_allclose(v, 0.7 * (1 - (1 - alpha) ** np.arange(40)), rtol=1e-9, atol=1e-12)
    w = 30.0
    sine = DifferenceVelocity(1, dt, tau)
    k = np.arange(20000)
    v = np.array([sine.update(np.array([np.sin(w * kk * dt)]))[0] for kk in k])
    z = np.exp(1j * w * dt)
    h = alpha * (1 - 1 / z) / dt / (1 - (1 - alpha) / z)
    expected = np.imag(h * np.exp(1j * w * k * dt))  # the response to Im(e^{i w t})
    np.testing.assert_allclose(v[-2000:], expected[-2000:], atol=1e-9 * abs(h))


def _sampled_run(**sim):
    from armbound.sim.simulation import ClosedLoop, _SampledRun

    s = _sampled("B", **sim)
    loop = ClosedLoop(s.plant, s.controller)
    return _SampledRun(loop, s, 1.0, loop.initial_state(s.q0, s.dq0))


def test_quantisation_noise_and_delay():
    """q is rounded to the encoder's resolution; with delay d the controller gets the
    measurement of d periods ago (the first one until then); the difference velocity is the
    reference's velocity plus the difference of the measured, quantised tracking error."""
    run = _sampled_run(quantization_q=1e-3, delay_samples=2, velocity="difference", velocity_filter=1e-12)
    dt, ref = run.dt, run.loop.controller.reference
    qs = [np.array([0.12345, -0.5, 0.0004]) + 1e-3 * k for k in range(5)]
    got = [run._measure(k * dt, q, np.zeros(3)) for k, q in enumerate(qs)]
    quant = [np.round(q / 1e-3) * 1e-3 for q in qs]
    for k, (qm, _vm) in enumerate(got):
        np.testing.assert_allclose(qm, quant[max(k - 2, 0)], atol=1e-15)
        assert np.all(np.abs(np.round(qm / 1e-3) - qm / 1e-3) < 1e-9)
    e1, e2 = quant[1] - ref(dt).q, quant[2] - ref(2 * dt).q
    np.testing.assert_allclose(got[4][1], ref(2 * dt).dq + (e2 - e1) / dt, rtol=1e-6)
    noisy = _sampled_run(quantization_q=1e-3, noise_q=1e-4, seed=3)
    qm, vm = noisy._measure(0.0, qs[0], np.ones(3))
    assert 0 < np.abs(qm - quant[0]).max() < 1e-3 and np.all(vm == 1.0)


@pytest.mark.parametrize("kind, velocity", [("B", "difference"), ("A", "difference"), ("C", "observer")])
def test_sampled_run_with_each_velocity(kind, velocity):
    """Each controller at 10 kHz with its velocity estimate, quantisation and one period of delay,
    0.3 s: it completes, and the torque stays inside the bounds."""
    s = _sampled(kind, control_rate=1e4, velocity=velocity, quantization_q=1e-5, delay_samples=1)
    res = simulate(s, duration=0.3)
    assert res.complete, res.message
    assert np.all(res.trajectory.mu >= res.torque_lower) and np.all(res.trajectory.mu <= res.torque_upper)


@pytest.mark.parametrize(
    "kind, extra, key",
    [
        ("state_feedback", 'velocity = "observer"', "simulation.velocity"),
        ("output_feedback", 'velocity = "measured"', "simulation.velocity"),
        ("state_feedback", 'velocity = "measured"\nvelocity_filter = 0.01', "simulation.velocity_filter"),
    ],
)
def test_velocity_keys_are_checked(tmp_path, capsys, kind, extra, key):
    src = PAPER["B"] if kind == "state_feedback" else PAPER["C"]
    f = gains_file(tmp_path, src, ("[simulation]\n", f'[simulation]\nmode = "sampled"\n{extra}\n'), name="v.toml")
    assert run_cli(f, figures=True, motion=True) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{key} = " in err, err


def test_weight_update_on_tanh_z2_is_exact():
    """With signal = "tanh" the sampled step advances the weights exactly under zero-order hold
    on tanh z2: theta+ = e^{-g s dt} theta - (1 - e^{-g s dt}) / s outer(tanh z2, phi)."""
    import dataclasses

    s = load(PAPER["B"])
    c = s.controller
    c = dataclasses.replace(c, network=dataclasses.replace(c.network, varsigma=0.3, signal="tanh"))
    dt = 0.01
    rt = SampledController(c, dt)
    rt.xc[:] = np.random.default_rng(9).normal(size=rt.xc.shape)
    theta0 = c.theta(rt.xc).copy()
    q, dq = s.q0 + 0.1, np.array([2.0, -1.5, 3.0])  # z2 beyond the linear range of tanh
    z1, alpha, z2, ref = c.errors(0.4, q, dq)
    assert np.abs(z2).max() > 1.0
    phi = c.network.phi(np.concatenate((q, dq, z1, z2, ref.q, ref.dq)))
    rt.step(0.4, q, dq)
    decay = np.exp(-c.network.gamma[:, None] * 0.3 * dt)
    expected = decay * theta0 - (1 - decay) / 0.3 * np.outer(np.tanh(z2), phi)
    np.testing.assert_allclose(c.theta(rt.xc), expected, rtol=1e-12, atol=1e-15)
