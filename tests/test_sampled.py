"""Sampled-data mode and the real-time controller step."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from armbound.build import load
from armbound.cli import main
from armbound.controllers import NonFiniteInput
from armbound.realtime import SampledController
from armbound.simulation import simulate

from conftest import PAPER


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

    from armbound.observer import HighGainObserver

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
    text = PAPER["A"].read_text().replace('output_dt = 0.001', 'output_dt = 0.001\ncontrol_rate = 500.0')
    text = text.replace("../urdf/rrp.urdf", str(PAPER["A"].parents[1] / "urdf" / "rrp.urdf"))
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["run", str(path), "--no-progress"]) == 2
    assert "simulation.control_rate = 500.0: applies to simulation.mode = 'sampled' only" in capsys.readouterr().err


def test_several_files_run_in_parallel(tmp_path, capsys):
    """`armbound run A B` runs each in its own process and writes each folder."""
    code = main(["run", str(PAPER["A"]), str(PAPER["B"]), "--duration", "0.2", "-o", str(tmp_path),
                 "--no-progress", "--no-figures"])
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
    text = PAPER["B"].read_text().replace('urdf = "../urdf/rrp.urdf"',
                                          f'urdf = "{(PAPER["B"].parent.parent / "urdf" / "rrp.urdf").as_posix()}"')
    text = text.replace("output_dt = 0.001               # [s]\n", "")
    text = text.replace("[simulation]\n", f'[simulation]\nmode = "sampled"\ncontrol_rate = {rate}\n')
    assert "output_dt" not in text
    f = tmp_path / "sampled.toml"
    f.write_text(text)
    setup = load(f)
    assert setup.simulation.output_dt == pytest.approx(every, rel=1e-12)
    res = simulate(setup, duration=0.02)
    assert res.complete
    np.testing.assert_allclose(np.diff(res.trajectory.t), every, rtol=1e-9)
