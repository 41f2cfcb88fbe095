"""The fast engine against the reference implementations: kernels against NumPy, the
coefficient-form Dormand-Prince against full-state stepping and against the naive baseline."""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest
from conftest import PAPER, ROOT, with_engine
from oracles import phi_direct

from armbound.control.rbf import RBFNetwork
from armbound.control.reference import Sinusoid
from armbound.io.build import load
from armbound.kernels import loop as kern
from armbound.sim.engine import GenericStepper, NNStepper, dopri5
from armbound.sim.simulation import ClosedLoop, SolverStats, _Recorder, simulate

sys.path.insert(0, str(ROOT / "benchmarks"))
from naive import run_naive  # noqa: E402


def test_phi_kernel_matches_numpy():
    """Compiled phi (grid and general centres, raw and normalised, with input selection and
    scaling) equals the direct NumPy sum to 1e-13."""
    rng = np.random.default_rng(4)
    for net in (
        RBFNetwork.paper(3, np.ones(3), 0.0),
        RBFNetwork.grid([np.linspace(-1, 1, 3)] * 8, 0.5, np.ones(2), 0.0),
        RBFNetwork(rng.normal(size=(300, 12)), rng.uniform(0.5, 2.0, 300), np.ones(3), 0.0),
        RBFNetwork.grid([np.linspace(-1, 1, 3)] * 4, 0.5, np.ones(1), 0.0).__class__(*_normalized_grid()),
        RBFNetwork(
            rng.normal(size=(50, 4)),
            np.full(50, 0.3),
            np.ones(1),
            0.0,
            normalize=True,
            inputs=np.array([3, 0, 5, 2]),
            shift=np.array([0.1, 0.0, -0.2, 0.3]),
            scale=np.array([0.5, 1.0, 2.0, 0.7]),
            z_dim=6,
        ),
    ):
        bundle = net.kernel_net(1)
        fac = np.empty(net._levels.shape) if net.grid_levels is not None else np.empty((1, 1))
        phi = np.empty(net.n_nodes)
        for _ in range(10):
            z = rng.normal(size=net.z_dim)
            kern.rbf_phi(z, bundle, phi, fac)
            np.testing.assert_allclose(phi, phi_direct(net, z), rtol=1e-13, atol=1e-300)


def _normalized_grid():
    g = RBFNetwork.grid([np.linspace(-1, 1, 3)] * 4, 0.5, np.ones(1), 0.0)
    return (g.centres, g.eta2, g.gamma, 0.0, g.grid_levels, None, None, None, None, True)


#: feedback gains k_f inside the bounded term for the tests that use one [N m s/rad] / [N s/m]
FEEDBACK = np.array([3.0, 0.002, 1.0])


def _learning_setup(key="B", reads="Z", signal="z2", feedback=False):
    """The paper scenario with a network that learns fast (200 random centres: the
    general-centres kernel), so that the weights shape the trajectory, and with q3 kept in
    [0.2, 0.6] m, away from the crossing of q3 = 0 where the loop amplifies round-off.
    ``reads``: "Z" for the paper's Z = [q, q', z1, z2], "reference" for the (q_d, q_d') blocks."""
    setup = load(PAPER[key])
    c = setup.controller
    c.reference = Sinusoid(
        np.array([0.5, 0.6, 0.2]), np.ones(3), np.array([0.0, np.pi / 2, 0.0]), np.array([0.0, 0.0, 0.4])
    )
    setup.q0 = np.array([0.05, 0.56, 0.35])
    rng = np.random.default_rng(5)
    if reads == "Z":
        centres = rng.uniform(-1, 1, size=(200, 12))
        net = RBFNetwork(centres, np.full(200, 0.5), np.array([2e3, 2e3, 2e3]), 1e-2, signal=signal)
    else:
        centres = rng.uniform(-1, 1, size=(200, 6))
        net = RBFNetwork(
            centres,
            np.full(200, 0.5),
            np.array([2e3, 2e3, 2e3]),
            1e-2,
            inputs=np.arange(12, 18),
            z_dim=18,
            signal=signal,
        )
    if feedback:  # the feedback -k_f z2 inside the bounded term (design = "tracking")
        net = dataclasses.replace(net, feedback=FEEDBACK)
    kw = dict(network=net, theta0=0.0)
    if key == "C":
        kw.update(observer=c.observer, pi0=c.pi0)
    setup.controller = type(c)(c.gains, c.reference, **kw)
    return setup


@pytest.mark.parametrize(
    "key,reads,signal,feedback",
    [
        ("B", "Z", "z2", False),
        ("C", "Z", "z2", False),
        ("B", "reference", "z2", False),
        ("C", "reference", "z2", False),
        ("B", "reference", "tanh", False),
        ("C", "Z", "tanh", False),
        ("B", "reference", "tanh", True),
        ("C", "Z", "z2", True),
    ],
)
def test_coefficient_form_step_equals_full_state_step(key, reads, signal, feedback):
    """One Dormand-Prince step from the same state (random weights, h = 1e-3): the coefficient
    form (theta never formed per stage) and full-state stepping agree to round-off in every
    stage, in the new state, in the fast states' error and in the dense output; with the paper's
    law and with the one on tanh z2 (NumPy's RBFNetwork.theta_dot against the compiled stages), and
    with the feedback k_f z2 inside the bounded term (NumPy's controller against the kernels)."""
    setup = _learning_setup(key, reads, signal, feedback)
    c = setup.controller
    loop = ClosedLoop(setup.plant, c)
    a = NNStepper(setup.plant, c, setup.q0, setup.dq0)
    rng = np.random.default_rng(0)
    a.TH[:] = rng.normal(scale=0.1, size=a.TH.shape)
    a.TN[:] = np.sum(a.TH**2, axis=1)
    y0 = loop.initial_state(setup.q0, setup.dq0)
    y0[6 : 6 + a.TH.size] = a.TH.ravel()
    b = GenericStepper(loop, y0)
    h = 1e-3
    for st in (a, b):
        st.start(0.3)
        st.step(0.3, h)
    np.testing.assert_allclose(a.KF[:, :6], b.ks[:, :6], rtol=1e-12, atol=1e-12)
    ra, rb = _Recorder(loop, 2), _Recorder(loop, 2)
    a.record(ra, 0.3 + 0.4 * h, 0.4, h)
    b.record(rb, 0.3 + 0.4 * h, 0.4, h)
    for name in ("q", "dq", "mu", "z2"):
        np.testing.assert_allclose(ra.arrays[name][0], rb.arrays[name][0], rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(ra.theta_norm[0], rb.theta_norm[0], rtol=1e-12)
    a.accept()
    b.accept()
    np.testing.assert_allclose(a.state(), b.state(), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("key", ["B", "C"])
def test_coefficient_form_run_matches_full_state_run(key):
    """Over 0.5 s the two steppers agree to 1e-6 in q and take step counts within 10 % (their
    error scaling of the weights differs: per-joint RMS against per-entry)."""
    setup = _learning_setup(key)
    loop = ClosedLoop(setup.plant, setup.controller)
    t_out = np.linspace(0.0, 0.5, 51)
    runs = {}
    for name, stepper in (
        ("coef", NNStepper(setup.plant, setup.controller, setup.q0, setup.dq0)),
        ("full", GenericStepper(loop, loop.initial_state(setup.q0, setup.dq0))),
    ):
        rec = _Recorder(loop, len(t_out))
        stats = SolverStats("RK45", 1e-6, 1e-8)
        dopri5(stepper, 0.5, 1e-6, 1e-8, np.inf, t_out, rec, None, stats)
        runs[name] = (rec.arrays["q"], rec.theta_norm, stats)
    (qa, na, sa), (qb, nb, sb) = runs["coef"], runs["full"]
    assert np.max(nb[-1]) > 1e-2, "the weights must matter in this test"
    assert abs(sa.steps - sb.steps) <= 0.1 * sb.steps
    np.testing.assert_allclose(qa, qb, atol=1e-6)
    np.testing.assert_allclose(na, nb, rtol=1e-4, atol=1e-9)


@pytest.mark.parametrize("key,duration", [("A", 2.0), ("B", 2.0), ("C", 2.0)])
def test_fast_engine_agrees_with_naive_reference(key, duration):
    """armbound's simulator and the naive solve_ivp baseline agree to 1e-5 in q (both RK45,
    rtol 1e-6, atol 1e-8). IV-C: compared where |q3| >= 0.2 m, outside the sensitive window
    around its first crossing of q3 = 0 (docs/method.md, "Deviations from the paper")."""
    setup = with_engine(load(PAPER[key]), "fast")
    res = simulate(setup, duration=duration)
    k = round(0.01 / setup.simulation.output_dt)  # a 0.01 s grid
    t_eval = res.trajectory.t[::k]
    q_naive, _, status = run_naive(load(PAPER[key]), duration, t_eval)
    assert status == 0 and res.complete
    q = res.trajectory.q[::k]
    mask = np.ones(len(q), bool) if key != "C" else (np.abs(q[:, 2]) >= 0.2) & (np.abs(q_naive[:, 2]) >= 0.2)
    assert mask.sum() > 50
    assert np.abs(q - q_naive)[mask].max() < 1e-5


def test_scipy_and_fast_engines_agree():
    """engine = 'fast' and engine = 'scipy' take the same Dormand-Prince steps on IV-B."""
    fast = simulate(with_engine(load(PAPER["B"]), "fast"), duration=1.0)
    ref = simulate(with_engine(load(PAPER["B"]), "scipy"), duration=1.0)
    assert fast.stats.steps == ref.stats.steps
    np.testing.assert_allclose(fast.trajectory.q, ref.trajectory.q, atol=1e-9)
    np.testing.assert_allclose(fast.trajectory.theta_norm, ref.trajectory.theta_norm, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(fast.final_state, ref.final_state, rtol=1e-6, atol=1e-9)


def test_per_joint_rho_fast_and_scipy_engines_agree():
    """Output feedback with one rho per joint (the double pendulum, rho = 2e-3 and 5e-4 s): the
    fast engine's compiled observer and scipy's engine on the NumPy observer agree over 1 s to
    1e-6 in q and 1e-3 of the peak in the velocity estimate, in step counts within 5 % (the two
    scale the weights' error differently)."""
    import dataclasses

    from conftest import EXAMPLES

    from armbound.control.observer import HighGainObserver

    base = load(EXAMPLES / "double_pendulum.toml")
    c = base.controller
    from armbound.control import OutputFeedbackNN

    of = OutputFeedbackNN(
        c.gains,
        c.reference,
        network=c.network,
        observer=HighGainObserver(1.0, np.array([2e-3, 5e-4])),
        pi0=(base.q0.copy(), np.zeros(2)),
    )
    fast = dataclasses.replace(with_engine(base, "fast"), controller=of)
    slow = dataclasses.replace(with_engine(load(EXAMPLES / "double_pendulum.toml"), "scipy"), controller=of)
    a, b = simulate(fast, duration=1.0), simulate(slow, duration=1.0)
    assert a.complete and b.complete and abs(a.stats.steps - b.stats.steps) <= 0.05 * b.stats.steps
    np.testing.assert_allclose(a.trajectory.q, b.trajectory.q, atol=1e-6)
    peak = np.abs(b.trajectory.dq_hat).max()
    np.testing.assert_allclose(a.trajectory.dq_hat, b.trajectory.dq_hat, atol=1e-3 * peak)
    # the rho of each joint matters: swapped, the estimates differ by far more than that
    swapped = dataclasses.replace(of, observer=HighGainObserver(1.0, np.array([5e-4, 2e-3])))
    c_ = simulate(dataclasses.replace(fast, controller=swapped), duration=1.0)
    assert np.abs(c_.trajectory.dq_hat - b.trajectory.dq_hat).max() > 2e-2 * peak


def test_every_engine_and_mode_has_its_runner():
    """simulate picks its runner from one registry: each engine a gains file may name, in
    continuous time, and the sampled-data loop whatever the engine; the runner names the
    engine the statistics report."""
    import typing

    from armbound.io.config import SimulationSection
    from armbound.sim.simulation import RUNNERS, runner_kind

    engines = typing.get_args(SimulationSection.model_fields["engine"].annotation)
    assert set(engines) == {"implicit", "fast", "scipy"}
    for engine in engines:
        cont = SimulationSection(duration=1.0, engine=engine)
        assert runner_kind(cont) == engine and RUNNERS[engine].engine == engine
        sampled = SimulationSection(duration=1.0, engine=engine, mode="sampled", control_rate=1000.0)
        assert runner_kind(sampled) == "sampled" and RUNNERS["sampled"].engine == "fast"
    assert RUNNERS["implicit"].method == "RODAS4" and RUNNERS["fast"].method is None
